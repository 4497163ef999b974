//! The replay agent: re-executes the recorded relative actions of the evaluation pair from its
//! start state. The simulator is deterministic and the reset restores the full state, so it must
//! succeed on (nearly) every pair: a check of the evaluation harness itself (resets, goal
//! rendering, oracle, horizons), not a policy.

use super::{Agent, AgentTrace, Episode, Observation};
use anyhow::Result;

pub struct ReplayAgent {
    /// rel_actions of every dataset frame (global index).
    actions: Vec<[f64; 7]>,
    /// Per slot: (episode, steps taken).
    slots: Vec<Option<(Episode, usize)>>,
}

impl ReplayAgent {
    pub fn new(actions: Vec<[f64; 7]>) -> ReplayAgent {
        ReplayAgent { actions, slots: Vec::new() }
    }
}

impl Agent for ReplayAgent {
    fn name(&self) -> &str {
        "replay"
    }

    fn needs_images(&self) -> bool {
        false
    }

    fn begin(&mut self, slot: usize, episode: Episode, _start: &Observation, _goal: &Observation) -> Result<()> {
        if self.slots.len() <= slot {
            self.slots.resize(slot + 1, None);
        }
        self.slots[slot] = Some((episode, 0));
        Ok(())
    }

    /// The recorded action of frame start + t; past the pair's end, hold still with the last
    /// gripper command.
    fn act(&mut self, slots: &[usize], _obs: &[&Observation]) -> Result<Vec<[f64; 7]>> {
        Ok(slots
            .iter()
            .map(|&s| {
                let (ep, t) = self.slots[s].as_mut().expect("begun slot");
                let f = ep.start + *t;
                *t += 1;
                if f < ep.end {
                    self.actions[f]
                } else {
                    let g = self.actions[ep.end.saturating_sub(1).max(ep.start)][6];
                    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, g]
                }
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
