//! Agents that act in the simulator toward a goal image: the DTAMP agent (plan milestones once,
//! follow them with the actor and the frozen Play-LMP skill decoder; optionally re-plan) and a
//! replay agent that re-executes a pair's recorded actions (a check of the harness).
//!
//! Agents are batched: the evaluator runs several rollouts in lockstep ("slots") and asks for one
//! action per active slot per step, so the networks see batches instead of single frames.

pub mod dtamp;
pub mod milestones;
pub mod replay;

use crate::data::sampler::STATE_DIM;
use anyhow::Result;

/// What an agent sees at one step.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Static camera image at the stored dataset size, H × W × 3 (empty for state-only agents).
    pub image: Vec<u8>,
    /// robot_obs ‖ scene_obs (raw, unnormalised).
    pub state: [f32; STATE_DIM],
}

impl Observation {
    pub fn empty() -> Observation {
        Observation { image: Vec::new(), state: [0.0; STATE_DIM] }
    }
}

/// The evaluation pair a rollout starts from (global dataset frames).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Episode {
    pub start: usize,
    pub end: usize,
}

/// Per-rollout extras an agent reports when the rollout ends.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AgentTrace {
    /// Seconds spent planning (the initial plan and any re-plans).
    pub plan_s: f64,
    /// Number of plans made.
    pub plans: usize,
    /// The initial plan g_1 … g_goal, for milestone dumps (empty for non-planning agents).
    pub plan: Vec<Vec<f32>>,
    /// Target switches (step, remaining, cause).
    pub switches: Vec<milestones::Switch>,
}

pub trait Agent {
    fn name(&self) -> &str;

    /// Whether observations need the camera image (state-only agents skip rendering).
    fn needs_images(&self) -> bool;

    /// Starts rollout `slot` from `start` toward the goal observation `goal`.
    fn begin(&mut self, slot: usize, episode: Episode, start: &Observation, goal: &Observation) -> Result<()>;

    /// One 7-d relative action for each of `slots`, given their current observations.
    fn act(&mut self, slots: &[usize], obs: &[&Observation]) -> Result<Vec<[f64; 7]>>;

    /// Ends rollout `slot` and returns what the agent recorded.
    fn finish(&mut self, slot: usize) -> AgentTrace;
}
