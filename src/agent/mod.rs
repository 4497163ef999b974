//! Agents that act in the simulator toward a goal image: the DTAMP agent (plan milestones once,
//! follow them with the actor and the frozen Play-LMP skill decoder; optionally re-plan; also the
//! DTAMP−LMP and GCBC policies, whose actor outputs raw actions), the Play-LMP baseline (skills
//! from the proposal prior), a replay agent that re-executes a pair's recorded actions (a check
//! of the harness, and the open-loop baseline) and the trivial random and zero-motion agents.
//!
//! Agents are batched: the evaluator runs several rollouts in lockstep ("slots") and asks for one
//! action per active slot per step, so the networks see batches instead of single frames.

pub mod dtamp;
pub mod factory;
pub mod milestones;
pub mod play_lmp;
pub mod replay;
pub mod skill_replay;
pub mod trivial;

use crate::data::augment::normalize_chw;
use crate::data::features::{ROBOT_FEATURES, state_features};
use crate::data::normalize::MinMaxNormalizer;
use crate::data::sampler::STATE_DIM;
use crate::data::store::Dataset;
use crate::nn::config::{NnConfig, ObsMode};
use crate::nn::models::lmp::{DecoderState, SkillAction, SkillDecoder};
use crate::nn::models::perception::Obs;
use crate::nn::rng::Noise;
use anyhow::{Result, anyhow};
use burn::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// What an agent sees at one step.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Static camera image at the stored dataset size, H × W × 3 (empty for state-only agents).
    pub image: Vec<u8>,
    /// The state features (`data::features`: robot_obs ‖ scene_obs, angles as sin and cos; not
    /// normalised).
    pub state: [f32; STATE_DIM],
}

impl Observation {
    pub fn empty() -> Observation {
        Observation { image: Vec::new(), state: [0.0; STATE_DIM] }
    }
}

/// One random generator per rollout slot, started from the agent's seed and the pair (its start
/// and end frames): a rollout's draws are its own, whichever rollouts share its batch, so a pair
/// scores the same in any subset of the pairs and an interrupted evaluation resumes exactly.
pub struct SlotRngs {
    tag: u64,
    rngs: Vec<ChaCha8Rng>,
}

impl SlotRngs {
    /// `tag` tells the agents' streams apart (each agent kind its own constant).
    pub fn new(seed: u64, tag: u64) -> SlotRngs {
        SlotRngs { tag: seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ tag, rngs: Vec::new() }
    }

    /// Starts slot `slot`'s generator for `episode`.
    pub fn begin(&mut self, slot: usize, episode: &Episode) {
        if self.rngs.len() <= slot {
            self.rngs.resize_with(slot + 1, || ChaCha8Rng::seed_from_u64(0));
        }
        let mut r = ChaCha8Rng::seed_from_u64(self.tag);
        r.set_stream((episode.start as u64) << 32 ^ episode.end as u64);
        self.rngs[slot] = r;
    }

    /// Runs `f` with the generators of `slots`, in that order, as per-row noise (borrowed in place:
    /// this runs at every step).
    pub fn noise<T>(&mut self, slots: &[usize], f: impl FnOnce(&mut Noise) -> T) -> T {
        let mut by_slot: Vec<Option<&mut ChaCha8Rng>> = self.rngs.iter_mut().map(Some).collect();
        let rows = slots.iter().map(|&s| by_slot[s].take().expect("one row per begun slot")).collect();
        f(&mut Noise::PerRow(rows))
    }
}

/// The evaluation pair a rollout starts from: its position `id` in the evaluated pair list (what
/// agents key their per-pair data by: pairs may share a start frame) and its global frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Episode {
    pub id: usize,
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
    /// The initial plan's sampled rows in planning space, row 0 the start (codes, or the normalised
    /// states of a state-space planner), for `evaluate --record-plans` (empty without a planner).
    pub planned: Vec<Vec<f32>>,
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

    /// Renames the agent in its reports (e.g. "DTAMP [DDPM-300]"); fixed names ignore it.
    fn set_name(&mut self, _name: String) {}
}

/// A (B, 1, …) network input from observations: the normalised image (rgb) or the min–max
/// scaled state (state mode).
pub fn observation_tensor(nn: &NnConfig, norm: &MinMaxNormalizer, dev: &Device, obs: &[&Observation]) -> Obs {
    let b = obs.len();
    match nn.obs {
        ObsMode::Rgb => {
            let s = nn.image_size;
            let n = 3 * s * s;
            let mut v = vec![0.0; b * n];
            for (o, out) in obs.iter().zip(v.chunks_mut(n)) {
                normalize_chw(&o.image, s, out);
            }
            Obs::Rgb(Tensor::from_data(TensorData::new(v, [b, 1, 3, s, s]), dev))
        }
        ObsMode::State => {
            // The network's leading `state_dim` features (the relative positions only when it reads them).
            let d = nn.state_dim;
            let mut v = vec![0.0; b * d];
            for (o, out) in obs.iter().zip(v.chunks_mut(d)) {
                norm.apply_into(&o.state[..d], out);
            }
            Obs::State(Tensor::from_data(TensorData::new(v, [b, 1, d]), dev))
        }
    }
}

/// What an agent would have seen at a recorded dataset frame (the static image for `Rgb`, the
/// raw robot_obs ‖ scene_obs for `State`).
pub fn recorded_observation(ds: &Dataset, mode: ObsMode, frame: usize) -> Result<Observation> {
    let mut o = Observation::empty();
    match mode {
        ObsMode::Rgb => {
            let size = ds.meta.static_size as usize;
            o.image = vec![0; size * size * 3];
            ds.static_image(frame, &mut o.image)?;
        }
        ObsMode::State => {
            let low = ds.low(frame)?;
            o.state = state_features(&low.robot_obs, &low.scene_obs);
        }
    }
    Ok(o)
}

/// A network output as one flat vector.
pub fn to_vec(t: Tensor<2>) -> Result<Vec<f32>> {
    t.try_into_vec_as::<f32>().map_err(|e| anyhow!("reading a network output: {e:?}"))
}

/// A flat vector as `n` equal rows.
pub fn rows(v: &[f32], n: usize) -> Vec<Vec<f32>> {
    let d = v.len() / n.max(1);
    v.chunks(d.max(1)).map(|c| c.to_vec()).collect()
}

/// Flat network outputs (B × A) as 7-d actions (missing dims are 0).
pub fn actions_from(v: &[f32], b: usize) -> Vec<[f64; 7]> {
    let a = v.len() / b.max(1);
    v.chunks(a.max(1)).map(|c| std::array::from_fn(|k| c.get(k).copied().unwrap_or(0.0) as f64)).collect()
}

/// The frozen skill decoder's recurrent state of one rollout: one hidden row per layer, `None`
/// at a skill's first frame.
pub type SkillState = Option<Vec<Vec<f32>>>;

/// What the skill decoder reads at one control step: the (B, 1, …) frames and, with
/// `lmp.decoder_proprio`, the (B, 1, ROBOT_FEATURES) normalised robot features.
pub struct DecoderInput {
    pub frames: Obs,
    pub proprio: Option<Tensor<3>>,
}

impl DecoderInput {
    /// The decoder's input for the current observations of a batch of rollouts.
    pub fn new(
        decoder: &SkillDecoder,
        nn: &NnConfig,
        norm: &MinMaxNormalizer,
        dev: &Device,
        obs: &[&Observation],
    ) -> Self {
        let proprio = decoder.uses_proprio().then(|| {
            let mut v = vec![0.0; obs.len() * ROBOT_FEATURES];
            for (o, out) in obs.iter().zip(v.chunks_mut(ROBOT_FEATURES)) {
                norm.robot_obs_into(&o.state, out);
            }
            Tensor::from_data(TensorData::new(v, [obs.len(), 1, ROBOT_FEATURES]), dev)
        });
        DecoderInput { frames: observation_tensor(nn, norm, dev, obs), proprio }
    }
}

/// One step of the skill decoder for a batch of rollouts: the action for each current frame under
/// its skill z (rows of `z`), continuing and then updating each rollout's recurrent state.
pub fn decode_step(
    decoder: &SkillDecoder,
    nn: &NnConfig,
    input: &DecoderInput,
    z: &[&[f32]],
    states: &mut [&mut SkillState],
    rule: SkillAction,
    noise: &mut Noise,
) -> Result<Vec<[f64; 7]>> {
    let b = z.len();
    let dev = input.frames.device();
    let zdim = z.first().map_or(0, |r| r.len());
    let zt = Tensor::from_data(TensorData::new(z.concat(), [b, zdim]), &dev);
    let (layers, hsize) = (nn.lmp.decoder_layers, nn.lmp.decoder_hidden);
    let hidden: Vec<Tensor<2>> = (0..layers)
        .map(|l| {
            let mut v = Vec::with_capacity(b * hsize);
            for s in states.iter() {
                match s.as_ref() {
                    Some(h) => v.extend_from_slice(&h[l]),
                    None => v.resize(v.len() + hsize, 0.0),
                }
            }
            Tensor::from_data(TensorData::new(v, [b, hsize]), &dev)
        })
        .collect();
    let (dist, state) = decoder.forward(&input.frames, input.proprio.as_ref(), zt, Some(&DecoderState { hidden }));
    let actions = dist.action(rule, nn.lmp.log_scale_min, noise).squeeze_dim::<2>(1);
    let actions = to_vec(actions)?;
    let state: Vec<Vec<f32>> = state.hidden.into_iter().map(to_vec).collect::<Result<_>>()?;
    for (i, s) in states.iter_mut().enumerate() {
        **s = Some(state.iter().map(|h| h[i * hsize..(i + 1) * hsize].to_vec()).collect());
    }
    Ok(actions_from(&actions, b))
}
