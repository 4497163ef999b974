//! The Play-LMP baseline (TACO-RL's evaluation protocol, calvin-reference §6.4): every
//! `replan_every` steps the proposal prior p(z | s_t, s_goal) gives a new skill z (sampled, as
//! TACO-RL's Play-LMP does), the skill decoder's recurrent state is reset, and the decoder turns
//! (frames since the skill started, z) into 7-d actions. No milestones, no critic.

use super::{
    Agent, AgentTrace, DecoderInput, Episode, Observation, SkillState, SlotRngs, decode_step, observation_tensor, rows,
    to_vec,
};
use crate::data::normalize::MinMaxNormalizer;
use crate::nn::config::{NnConfig, ObsMode};
use crate::nn::models::lmp::{Lmp, SkillAction};
use anyhow::Result;
use burn::prelude::*;
use std::time::Instant;

/// The trained Play-LMP networks (inference copies).
pub struct LmpPolicy {
    pub nn: NnConfig,
    pub lmp: Lmp,
    pub state_norm: MinMaxNormalizer,
    pub device: Device,
}

struct Slot {
    goal: Observation,
    /// Steps since the current skill was drawn.
    age: usize,
    z: Vec<f32>,
    hidden: SkillState,
    trace: AgentTrace,
}

pub struct PlayLmpAgent {
    policy: LmpPolicy,
    /// Steps one skill is executed before the prior is asked again (TACO-RL: 15; ours: 16).
    replan_every: usize,
    /// How the skill decoder's output becomes the action (`eval.skill_action`).
    action: SkillAction,
    slots: Vec<Option<Slot>>,
    /// Each rollout's skill and action draws.
    rngs: SlotRngs,
    label: String,
}

impl PlayLmpAgent {
    pub fn new(policy: LmpPolicy, replan_every: usize, action: SkillAction, seed: u64) -> Self {
        PlayLmpAgent {
            policy,
            replan_every: replan_every.max(1),
            action,
            slots: Vec::new(),
            rngs: SlotRngs::new(seed, 0x1A4B),
            label: "Play-LMP".into(),
        }
    }

    /// Renames the agent in its reports (e.g. "Play-LMP [skill action mode]").
    pub fn set_label(&mut self, label: String) {
        self.label = label;
    }
}

impl Agent for PlayLmpAgent {
    fn name(&self) -> &str {
        &self.label
    }

    fn set_name(&mut self, name: String) {
        self.label = name;
    }

    fn needs_images(&self) -> bool {
        self.policy.nn.obs == ObsMode::Rgb
    }

    fn begin(&mut self, slot: usize, episode: Episode, _start: &Observation, goal: &Observation) -> Result<()> {
        self.rngs.begin(slot, &episode);
        if self.slots.len() <= slot {
            self.slots.resize_with(slot + 1, || None);
        }
        self.slots[slot] =
            Some(Slot { goal: goal.clone(), age: 0, z: Vec::new(), hidden: None, trace: AgentTrace::default() });
        Ok(())
    }

    fn act(&mut self, slots: &[usize], obs: &[&Observation]) -> Result<Vec<[f64; 7]>> {
        let p = &self.policy;
        let tensor = |o: &[&Observation]| observation_tensor(&p.nn, &p.state_norm, &p.device, o);
        // 1. A new skill z ~ p(z | s, s_goal) where one is due, in one batch.
        let due: Vec<usize> = (0..slots.len())
            .filter(|&i| self.slots[slots[i]].as_ref().is_some_and(|x| x.z.is_empty() || x.age >= self.replan_every))
            .collect();
        if !due.is_empty() {
            let t0 = Instant::now();
            let s = tensor(&due.iter().map(|&i| obs[i]).collect::<Vec<_>>());
            let g =
                tensor(&due.iter().map(|&i| &self.slots[slots[i]].as_ref().expect("slot").goal).collect::<Vec<_>>());
            let prior = p.lmp.proposal.forward(&s, &g);
            let due_slots: Vec<usize> = due.iter().map(|&i| slots[i]).collect();
            let z = rows(&to_vec(self.rngs.noise(&due_slots, |noise| prior.rsample(noise)))?, due.len());
            let share = t0.elapsed().as_secs_f64() / due.len() as f64;
            for (&i, z) in due.iter().zip(z) {
                let x = self.slots[slots[i]].as_mut().expect("slot");
                x.z = z;
                x.age = 0;
                x.hidden = None;
                x.trace.plans += 1;
                x.trace.plan_s += share;
            }
        }
        // 2. The decoder's action for every slot.
        let input = DecoderInput::new(&p.lmp.decoder, &p.nn, &p.state_norm, &p.device, obs);
        let (mut zs, mut states): (Vec<&[f32]>, Vec<&mut SkillState>) = (Vec::new(), Vec::new());
        let mut by_slot: Vec<Option<&mut Slot>> = self.slots.iter_mut().map(Option::as_mut).collect();
        for &s in slots {
            let Slot { z, hidden, age, .. } = by_slot[s].take().expect("slot");
            *age += 1;
            zs.push(z.as_slice());
            states.push(hidden);
        }
        let action = self.action;
        self.rngs.noise(slots, |noise| decode_step(&p.lmp.decoder, &p.nn, &input, &zs, &mut states, action, noise))
    }

    fn finish(&mut self, slot: usize) -> AgentTrace {
        self.slots.get_mut(slot).and_then(Option::take).map(|x| x.trace).unwrap_or_default()
    }
}
