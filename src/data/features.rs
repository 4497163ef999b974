//! What a network reads of a state: robot_obs ‖ scene_obs with every Euler angle as (sin, cos),
//! continuous where the raw angle wraps at ±π (CALVIN's neutral TCP roll sits there, and min–max
//! scaling would throw a still hand from one end of the range to the other). Built in one place for
//! the training frames and for what an agent observes.

use crate::sim::env::{ROBOT_OBS_DIM, SCENE_OBS_DIM};

/// robot_obs features: TCP xyz, sin and cos of its Euler xyz, gripper width, 7 joints, the last
/// gripper command.
pub const ROBOT_FEATURES: usize = ROBOT_OBS_DIM + 3;
/// scene_obs features: the 6 door / light values, then per block xyz and sin, cos of its Euler xyz.
pub const SCENE_FEATURES: usize = SCENE_OBS_DIM + 9;
/// The state vector of the state variant (51).
pub const STATE_DIM: usize = ROBOT_FEATURES + SCENE_FEATURES;
/// Where the last gripper command (robot_obs[14]) sits among the features.
pub const GRIPPER_COMMAND: usize = ROBOT_FEATURES - 1;

/// Appends xyz, then sin and cos of the Euler angles, of a (position, Euler) sextuple.
fn pose(p: &[f64], out: &mut impl FnMut(f64)) {
    p[..3].iter().for_each(|&v| out(v));
    p[3..6].iter().for_each(|&a| out(a.sin()));
    p[3..6].iter().for_each(|&a| out(a.cos()));
}

/// The features of one frame.
pub fn state_features(robot_obs: &[f64], scene_obs: &[f64]) -> [f32; STATE_DIM] {
    let mut v = [0f32; STATE_DIM];
    let mut i = 0;
    let mut push = |x: f64| {
        v[i] = x as f32;
        i += 1;
    };
    pose(&robot_obs[..6], &mut push);
    robot_obs[6..ROBOT_OBS_DIM].iter().for_each(|&x| push(x));
    scene_obs[..6].iter().for_each(|&x| push(x));
    for b in 0..3 {
        pose(&scene_obs[6 + 6 * b..12 + 6 * b], &mut push);
    }
    debug_assert_eq!(i, STATE_DIM);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_roll_across_plus_minus_pi_stays_close() {
        let mut r = [0.0; ROBOT_OBS_DIM];
        let s = [0.0; SCENE_OBS_DIM];
        r[3] = std::f64::consts::PI - 1e-3;
        r[14] = -1.0;
        let a = state_features(&r, &s);
        r[3] = -std::f64::consts::PI + 1e-3;
        let b = state_features(&r, &s);
        let d: f32 = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum();
        assert!(d < 3e-3, "the raw roll jumps by 2π, its features by {d}");
        assert_eq!(a[GRIPPER_COMMAND], -1.0);
        assert_eq!(
            (a[3], a[6]),
            ((std::f64::consts::PI - 1e-3).sin() as f32, (std::f64::consts::PI - 1e-3).cos() as f32)
        );
        assert_eq!(STATE_DIM, 51);
    }
}
