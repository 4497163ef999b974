//! `SimState`: everything needed to put an environment back exactly where it was — MuJoCo's full
//! integration state (time, qpos, qvel, act, warm start, ctrl, …) plus our logical state (lights,
//! button edge detector, switch level, the controller's integrated target pose and last gripper
//! command). It flattens to a fixed-length `f64` vector for the HDF5 store.

use serde::{Deserialize, Serialize};

/// Version of the flat layout; bump when the layout changes.
pub const SIM_STATE_VERSION: f64 = 1.0;

/// Logical (non-physical) scene state, updated once per control step after physics.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Logic {
    pub led: bool,
    pub bulb: bool,
    /// Whether the button was pressed at the previous step (rising-edge detector).
    pub button_pressed: bool,
    /// The switch's logical level (on above half travel).
    pub switch_on: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimState {
    /// `mj_getState(mjSTATE_INTEGRATION)`.
    pub physics: Vec<f64>,
    pub logic: Logic,
    /// Controller target TCP position (world, m).
    pub target_pos: [f64; 3],
    /// Controller target TCP orientation, CALVIN Euler (accumulates without wrapping).
    pub target_euler: [f64; 3],
    /// Last gripper command (+1 open, −1 close).
    pub gripper_action: f64,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StateError {
    #[error("sim_state has {got} values, this model needs {want}")]
    Length { got: usize, want: usize },
    #[error("sim_state layout version {got}, this build reads {want}")]
    Version { got: f64, want: f64 },
    #[error("sim_state contains a non-finite value at index {0}")]
    NonFinite(usize),
}

/// Number of values after the physics block: version, 4 logic flags, 3 + 3 target, gripper.
const EXTRA: usize = 12;

impl SimState {
    /// Length of the flat vector for a model whose integration state has `physics_len` values.
    /// Length of the physics block of a flat vector of `flat_len` values (inverse of `flat_len`).
    pub fn physics_len_of(flat_len: usize) -> usize {
        flat_len.saturating_sub(EXTRA)
    }

    pub fn flat_len(physics_len: usize) -> usize {
        physics_len + EXTRA
    }

    pub fn to_flat(&self) -> Vec<f64> {
        let mut v = Vec::with_capacity(self.physics.len() + EXTRA);
        self.write_flat(&mut v);
        v
    }

    /// Appends the flat form to `out` (no allocation when `out` has capacity).
    pub fn write_flat(&self, out: &mut Vec<f64>) {
        out.extend_from_slice(&self.physics);
        let b = |x: bool| if x { 1.0 } else { 0.0 };
        out.push(SIM_STATE_VERSION);
        out.extend([b(self.logic.led), b(self.logic.bulb), b(self.logic.button_pressed), b(self.logic.switch_on)]);
        out.extend_from_slice(&self.target_pos);
        out.extend_from_slice(&self.target_euler);
        out.push(self.gripper_action);
    }

    pub fn from_flat(v: &[f64], physics_len: usize) -> Result<SimState, StateError> {
        let want = physics_len + EXTRA;
        if v.len() != want {
            return Err(StateError::Length { got: v.len(), want });
        }
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(StateError::NonFinite(i));
        }
        let e = &v[physics_len..];
        if e[0] != SIM_STATE_VERSION {
            return Err(StateError::Version { got: e[0], want: SIM_STATE_VERSION });
        }
        Ok(SimState {
            physics: v[..physics_len].to_vec(),
            logic: Logic { led: e[1] > 0.5, bulb: e[2] > 0.5, button_pressed: e[3] > 0.5, switch_on: e[4] > 0.5 },
            target_pos: [e[5], e[6], e[7]],
            target_euler: [e[8], e[9], e[10]],
            gripper_action: e[11],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_round_trip_and_errors() {
        let s = SimState {
            physics: vec![0.5, -1.0, 2.0],
            logic: Logic { led: true, bulb: false, button_pressed: true, switch_on: false },
            target_pos: [0.1, 0.2, 0.3],
            target_euler: [3.0, 0.0, -1.5],
            gripper_action: -1.0,
        };
        let flat = s.to_flat();
        assert_eq!(flat.len(), SimState::flat_len(3));
        assert_eq!(SimState::from_flat(&flat, 3).unwrap(), s);
        assert_eq!(SimState::from_flat(&flat[1..], 3), Err(StateError::Length { got: 14, want: 15 }));
        let mut bad = flat.clone();
        bad[3] = 7.0;
        assert!(matches!(SimState::from_flat(&bad, 3), Err(StateError::Version { .. })));
        bad = flat;
        bad[0] = f64::NAN;
        assert_eq!(SimState::from_flat(&bad, 3), Err(StateError::NonFinite(0)));
    }
}
