//! The trivial agents, rows of every comparison: uniformly random actions and no motion at all.
//! Neither looks at its observations; a learned agent at or below them has learned nothing the
//! benchmark measures.

use super::{Agent, AgentTrace, Episode, Observation};
use crate::data::features::GRIPPER_COMMAND;
use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Uniform random actions: the six end-effector dims in [−1, 1], the gripper ±1 with equal odds
/// (the robustness experiment's perturbation at p = 1). Each rollout draws from its own generator,
/// seeded by (seed, pair), so the result does not depend on batching.
pub struct RandomAgent {
    seed: u64,
    slots: Vec<Option<ChaCha8Rng>>,
}

impl RandomAgent {
    pub fn new(seed: u64) -> RandomAgent {
        RandomAgent { seed, slots: Vec::new() }
    }
}

impl Agent for RandomAgent {
    fn name(&self) -> &str {
        "random"
    }

    fn needs_images(&self) -> bool {
        false
    }

    fn begin(&mut self, slot: usize, episode: Episode, _start: &Observation, _goal: &Observation) -> Result<()> {
        if self.slots.len() <= slot {
            self.slots.resize(slot + 1, None);
        }
        let key = (episode.start as u64) << 32 ^ episode.end as u64;
        self.slots[slot] = Some(ChaCha8Rng::seed_from_u64(self.seed.wrapping_mul(0x9E37_79B9) ^ key));
        Ok(())
    }

    fn act(&mut self, slots: &[usize], _obs: &[&Observation]) -> Result<Vec<[f64; 7]>> {
        Ok(slots
            .iter()
            .map(|&s| {
                let rng = self.slots[s].as_mut().expect("begun slot");
                let mut a = [0.0; 7];
                for v in a.iter_mut().take(6) {
                    *v = rng.random_range(-1.0..=1.0);
                }
                a[6] = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                a
            })
            .collect())
    }

    fn finish(&mut self, slot: usize) -> AgentTrace {
        if let Some(s) = self.slots.get_mut(slot) {
            *s = None;
        }
        AgentTrace::default()
    }
}

/// No motion: every action is zero, the gripper command stays what it was at the start.
#[derive(Default)]
pub struct ZeroAgent {
    grippers: Vec<f64>,
}

impl Agent for ZeroAgent {
    fn name(&self) -> &str {
        "zero (no motion)"
    }

    fn needs_images(&self) -> bool {
        false
    }

    fn begin(&mut self, slot: usize, _episode: Episode, start: &Observation, _goal: &Observation) -> Result<()> {
        if self.grippers.len() <= slot {
            self.grippers.resize(slot + 1, 1.0);
        }
        self.grippers[slot] = if start.state[GRIPPER_COMMAND] >= 0.0 { 1.0 } else { -1.0 };
        Ok(())
    }

    fn act(&mut self, slots: &[usize], _obs: &[&Observation]) -> Result<Vec<[f64; 7]>> {
        Ok(slots.iter().map(|&s| [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self.grippers[s]]).collect())
    }

    fn finish(&mut self, _slot: usize) -> AgentTrace {
        AgentTrace::default()
    }
}
