//! Skill replay: a diagnostic of the frozen Play-LMP skill decoder (ours, not in the paper).
//!
//! Every `skill_duration` steps D the skill is the recognition network's posterior mean tanh(μ) of
//! the pair's *recorded* window [start + kD, start + kD + D) — exactly the labels the DTAMP actor
//! learns to imitate — and the decoder executes it in closed loop on the frames the agent really
//! sees, its recurrent state reset at each new skill. Its success bounds what any actor choosing
//! skills can reach with this decoder; [`Replay`](super::replay) (the recorded actions) bounds the
//! harness.

use super::play_lmp::LmpPolicy;
use super::{
    Agent, AgentTrace, DecoderInput, Episode, Observation, SkillState, SlotRngs, decode_step, observation_tensor,
    recorded_observation, rows, to_vec,
};
use crate::data::sampler::window_slot;
use crate::data::store::{Dataset, Pair};
use crate::nn::config::ObsMode;
use crate::nn::models::lmp::SkillAction;
use anyhow::{Result, anyhow};
use burn::prelude::*;

struct Slot {
    /// The recorded skills z_0, z_1, … of this pair.
    skills: Vec<Vec<f32>>,
    step: usize,
    hidden: SkillState,
}

pub struct SkillReplayAgent {
    policy: LmpPolicy,
    duration: usize,
    action: SkillAction,
    /// Recorded skills per pair, by its position in the evaluated pair list (`Episode::id`).
    skills: Vec<Vec<Vec<f32>>>,
    slots: Vec<Option<Slot>>,
    /// Each rollout's action draws (`skill_action = "sample"`).
    rngs: SlotRngs,
    label: String,
}

impl SkillReplayAgent {
    /// Labels the recorded windows of every pair (one recognition pass per batch of windows).
    pub fn new(
        policy: LmpPolicy,
        ds: &Dataset,
        pairs: &[Pair],
        duration: usize,
        action: SkillAction,
        seed: u64,
        label: &str,
    ) -> Result<Self> {
        let duration = duration.max(1);
        let mut windows = Vec::new();
        for (id, p) in pairs.iter().enumerate() {
            windows.extend(pair_windows(ds, p, duration)?.into_iter().map(|w| (id, w)));
        }
        let mut skills: Vec<Vec<Vec<f32>>> = vec![Vec::new(); pairs.len()];
        for chunk in windows.chunks(64) {
            let w: Vec<(usize, usize)> = chunk.iter().map(|&(_, w)| w).collect();
            for (&(id, _), z) in chunk.iter().zip(recognise(&policy, ds, &w)?) {
                skills[id].push(z);
            }
        }
        Ok(SkillReplayAgent {
            policy,
            duration,
            action,
            skills,
            slots: Vec::new(),
            rngs: SlotRngs::new(seed, 0x5C1A),
            label: label.to_string(),
        })
    }
}

/// The recorded windows (first frame f, length ℓ) of a pair: f = start + kD while f < end, ℓ = D
/// cut so that the frame after the window (the padding frame) is still in the episode.
fn pair_windows(ds: &Dataset, p: &Pair, duration: usize) -> Result<Vec<(usize, usize)>> {
    let (k, _) = ds.locate(p.start).ok_or_else(|| anyhow!("frame {} is not in {}", p.start, ds.dir.display()))?;
    let e = &ds.meta.episodes[k];
    let last = e.start + e.len - 1;
    Ok((p.start..p.end).step_by(duration).filter(|&f| f < last).map(|f| (f, duration.min(last - f))).collect())
}

/// tanh(μ) of q(z | window) for each padded window, padded like the skill labels (slots past ℓ
/// show the frame after the window with zero eef action and the last gripper command).
pub(crate) fn recognise(policy: &LmpPolicy, ds: &Dataset, windows: &[(usize, usize)]) -> Result<Vec<Vec<f32>>> {
    let t = policy.nn.lmp.window;
    let b = windows.len();
    let mut frames = Vec::with_capacity(b * t);
    let mut actions = Vec::with_capacity(b * t * 7);
    for &(f, l) in windows {
        let recorded = ds.rel_actions(f, f + l)?;
        for i in 0..t {
            let (frame, action_frame, pad) = window_slot(f, l, i);
            frames.push(recorded_observation(ds, policy.nn.obs, frame)?);
            let mut a = recorded[action_frame - f].map(|x| x as f32);
            if pad {
                a[..6].fill(0.0);
            }
            actions.extend_from_slice(&a);
        }
    }
    let refs: Vec<&Observation> = frames.iter().collect();
    let obs = observation_tensor(&policy.nn, &policy.state_norm, &policy.device, &refs).into_sequences(b, t);
    let a = Tensor::from_data(TensorData::new(actions, [b, t, 7]), &policy.device);
    let z = policy.lmp.skill_mean(&obs, a);
    Ok(rows(&to_vec(z)?, b))
}

impl Agent for SkillReplayAgent {
    fn name(&self) -> &str {
        &self.label
    }

    fn set_name(&mut self, name: String) {
        self.label = name;
    }

    fn needs_images(&self) -> bool {
        self.policy.nn.obs == ObsMode::Rgb
    }

    fn begin(&mut self, slot: usize, episode: Episode, _start: &Observation, _goal: &Observation) -> Result<()> {
        self.rngs.begin(slot, &episode);
        if self.slots.len() <= slot {
            self.slots.resize_with(slot + 1, || None);
        }
        let skills = self.skills.get(episode.id).cloned().filter(|z| !z.is_empty()).ok_or_else(|| {
            anyhow!("skill replay: pair {} ({}→{}) was not labelled", episode.id, episode.start, episode.end)
        })?;
        self.slots[slot] = Some(Slot { skills, step: 0, hidden: None });
        Ok(())
    }

    fn act(&mut self, slots: &[usize], obs: &[&Observation]) -> Result<Vec<[f64; 7]>> {
        let p = &self.policy;
        let input = DecoderInput::new(&p.lmp.decoder, &p.nn, &p.state_norm, &p.device, obs);
        let (mut zs, mut states): (Vec<&[f32]>, Vec<&mut SkillState>) = (Vec::new(), Vec::new());
        let mut by_slot: Vec<Option<&mut Slot>> = self.slots.iter_mut().map(Option::as_mut).collect();
        for &s in slots {
            let Slot { skills, step, hidden } = by_slot[s].take().expect("slot");
            // After the recorded pair the last skill keeps going (the oracle decides success).
            let k = (*step / self.duration).min(skills.len() - 1);
            if step.is_multiple_of(self.duration) {
                *hidden = None;
            }
            *step += 1;
            zs.push(skills[k].as_slice());
            states.push(hidden);
        }
        let action = self.action;
        self.rngs.noise(slots, |noise| decode_step(&p.lmp.decoder, &p.nn, &input, &zs, &mut states, action, noise))
    }

    fn finish(&mut self, slot: usize) -> AgentTrace {
        let plans = self.slots.get_mut(slot).and_then(Option::take).map_or(0, |x| x.skills.len());
        AgentTrace { plans, ..AgentTrace::default() }
    }
}
