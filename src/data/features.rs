//! What a network reads of a state: robot_obs ‖ scene_obs with every Euler angle as (sin, cos),
//! continuous where the raw angle wraps at ±π (CALVIN's neutral TCP roll sits there, and min–max
//! scaling would throw a still hand from one end of the range to the other), then each block's
//! position relative to the TCP. Built in one place for the training frames and for what an agent
//! observes. A network with `state_dim = BASE_STATE_DIM` reads the first 51 features only (the
//! layout before the relative positions).

use crate::sim::env::{ROBOT_OBS_DIM, SCENE_OBS_DIM};

/// robot_obs features: TCP xyz, sin and cos of its Euler xyz, gripper width, 7 joints, the last
/// gripper command.
pub const ROBOT_FEATURES: usize = ROBOT_OBS_DIM + 3;
/// scene_obs features: the 6 door / light values, then per block xyz and sin, cos of its Euler xyz.
pub const SCENE_FEATURES: usize = SCENE_OBS_DIM + 9;
/// robot_obs and scene_obs features without the relative positions (51).
pub const BASE_STATE_DIM: usize = ROBOT_FEATURES + SCENE_FEATURES;
/// Each block's xyz minus the TCP's (ours: the hand-to-block offset a grasp needs, which min–max
/// scaling of the two absolute positions would otherwise leave the network to rebuild).
pub const RELATIVE_FEATURES: usize = 9;
/// The whole state vector of the state variant (60).
pub const STATE_DIM: usize = BASE_STATE_DIM + RELATIVE_FEATURES;
/// Why a network of `state_dim` features cannot read these states (`None` when it can: the leading
/// `BASE_STATE_DIM`, or all `STATE_DIM`).
pub fn state_width_error(state_dim: usize) -> Option<String> {
    (state_dim != BASE_STATE_DIM && state_dim != STATE_DIM).then(|| {
        format!(
            "state_dim = {state_dim}: state mode reads {BASE_STATE_DIM} features (without the blocks' positions relative to the TCP) or {STATE_DIM} (with them)"
        )
    })
}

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
    for b in 0..3 {
        (0..3).for_each(|k| push(scene_obs[6 + 6 * b + k] - robot_obs[k]));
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
        assert_eq!(STATE_DIM, 60);
        assert!(state_width_error(51).is_none() && state_width_error(60).is_none());
        assert!(state_width_error(39).is_some_and(|e| e.contains("state_dim = 39")));
    }

    #[test]
    fn the_relative_features_are_each_block_minus_the_tcp() {
        let mut r = [0.0; ROBOT_OBS_DIM];
        let mut s = [0.0; SCENE_OBS_DIM];
        r[..3].copy_from_slice(&[0.1, -0.2, 0.5]);
        for b in 0..3 {
            s[6 + 6 * b..9 + 6 * b].copy_from_slice(&[0.3 * b as f64, 0.1, 0.45 + 0.01 * b as f64]);
        }
        let f = state_features(&r, &s);
        for b in 0..3 {
            let rel = &f[BASE_STATE_DIM + 3 * b..BASE_STATE_DIM + 3 * b + 3];
            let want = [0.3 * b as f64 - 0.1, 0.3, -0.05 + 0.01 * b as f64];
            for k in 0..3 {
                assert!((rel[k] as f64 - want[k]).abs() < 1e-6, "block {b}: {rel:?} against {want:?}");
            }
        }
        // The leading BASE_STATE_DIM features keep the layout before the offsets: the absolute
        // block positions after the robot features and the 6 door / light values.
        for b in 0..3 {
            let at = ROBOT_FEATURES + 6 + 9 * b;
            assert_eq!(&f[at..at + 3], &[(0.3 * b as f64) as f32, 0.1, (0.45 + 0.01 * b as f64) as f32]);
        }
    }
}
