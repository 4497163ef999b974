//! Waypoint following with CALVIN relative actions.

use crate::sim::SimError;
use crate::sim::env::Env;
use crate::sim::math::{self, Vec3};

/// A TCP waypoint: position, CALVIN Euler orientation and gripper command (+1 open, −1 close).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    pub pos: Vec3,
    pub euler: Vec3,
    pub gripper: f64,
}

/// The relative action that moves the controller's target toward `wp`, at most `speed` (0…1] of
/// the maximal per-step motion on each axis.
pub fn action_toward(env: &Env, wp: &Waypoint, speed: f64, max_rel_pos: f64, max_rel_orn: f64) -> [f64; 7] {
    let (tp, te) = env.target_pose();
    let mut a = [0.0; 7];
    for k in 0..3 {
        a[k] = ((wp.pos[k] - tp[k]) / max_rel_pos).clamp(-speed, speed);
        a[k + 3] = (math::wrap_to_pi(wp.euler[k] - te[k]) / max_rel_orn).clamp(-speed, speed);
    }
    a[6] = wp.gripper;
    a
}

/// Steps toward `wp` until the *measured* TCP is within `tol` metres of it (and the target has
/// arrived), or `max_steps` have passed. Returns the number of steps taken and whether it arrived.
pub fn move_to(
    env: &mut Env,
    wp: &Waypoint,
    speed: f64,
    tol: f64,
    max_steps: usize,
    scale: (f64, f64),
) -> Result<(usize, bool), SimError> {
    for n in 0..max_steps {
        let a = action_toward(env, wp, speed, scale.0, scale.1);
        let (tcp, _) = env.tcp_pose_rot();
        let target_done = a[..6].iter().all(|x| x.abs() < 1e-9);
        if target_done && math::norm(math::sub(tcp, wp.pos)) < tol {
            return Ok((n, true));
        }
        env.step(&a)?;
    }
    Ok((max_steps, false))
}

/// Holds the current target for `steps` control steps with the given gripper command.
pub fn hold(env: &mut Env, gripper: f64, steps: usize) -> Result<(), SimError> {
    for _ in 0..steps {
        env.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, gripper])?;
    }
    Ok(())
}
