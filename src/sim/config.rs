//! The simulator's own settings: `[sim]` (controller, physics) and `[render]` (camera sizes) of the
//! application config, which re-exports them.

use serde::{Deserialize, Serialize};

/// Simulator and controller settings (`[sim]`).
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Physics steps per control step (control runs at 1 / (substeps · timestep) Hz).
    pub substeps: usize,
    /// Metres of target motion per unit of relative position action (CALVIN: 0.02).
    pub max_rel_pos: f64,
    /// Radians of target rotation per unit of relative orientation action (CALVIN: 0.05).
    pub max_rel_orn: f64,
    /// Speed limit on the joint targets, rad/s.
    pub max_joint_vel: f64,
    pub ik_iterations: usize,
    /// Damping λ of the damped-least-squares IK.
    pub ik_damping: f64,
    /// Gain of the null-space pull toward the home posture.
    pub ik_null_gain: f64,
    pub workspace_min: [f64; 3],
    pub workspace_max: [f64; 3],
    /// Physics steps after a reset so that placed blocks come to rest.
    pub settle_steps: usize,
    /// Robustness experiment (paper Table 5): with this probability a control step executes a
    /// uniformly random action instead of the commanded one (collection and evaluation).
    #[serde(default)]
    pub random_action_prob: f64,
}

/// Camera image sizes (`[render]`).
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RenderConfig {
    pub static_size: u32,
    pub gripper_size: u32,
}
