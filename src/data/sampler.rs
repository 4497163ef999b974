//! Training batches from play data (dtamp-reference §4): Play-LMP windows and DTAMP milestone
//! sequences, augmented on worker threads (rayon) and prefetched on a background thread so the
//! trainer does not wait for data in steady state.
//!
//! Determinism: batch k draws everything from `ChaCha8Rng::seed_from_u64(seed)` on stream k, and each
//! sample from its own sub-seed, so batches do not depend on thread scheduling and a resumed run
//! continues with exactly the batches an uninterrupted one would have seen (the only sampler state to
//! checkpoint is the batch counter).

use super::augment::{AugmentConfig, Draw, augment_chw, normalize_chw};
use super::store::EpisodeData;
pub use crate::data::features::STATE_DIM;
use crate::data::features::{ROBOT_FEATURES, state_features};
use crate::data::normalize::MinMaxNormalizer;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::time::{Duration, Instant};

/// Dimension of a Play-LMP skill latent z.
pub const SKILL_DIM: usize = 16;

/// The training episodes of a dataset, in memory.
#[derive(Debug, Clone)]
pub struct PlayData {
    /// Static image side.
    pub size: usize,
    /// All frames' static images, H × W × 3 each, episodes concatenated.
    pub images: Vec<u8>,
    pub rel_actions: Vec<[f32; 7]>,
    /// The state features of every frame (`data::features`: robot_obs ‖ scene_obs, angles as sin, cos).
    pub states: Vec<[f32; STATE_DIM]>,
    /// (first frame, length) of each episode, indices into the arrays above.
    pub episodes: Vec<(usize, usize)>,
}

impl PlayData {
    pub fn from_episodes(eps: &[EpisodeData]) -> PlayData {
        let size = eps.first().map(|e| e.static_size as usize).unwrap_or(0);
        let mut d =
            PlayData { size, images: Vec::new(), rel_actions: Vec::new(), states: Vec::new(), episodes: Vec::new() };
        for e in eps {
            d.episodes.push((d.rel_actions.len(), e.len()));
            d.images.extend_from_slice(&e.rgb_static);
            d.rel_actions.extend(e.rel_actions.iter().map(|a| a.map(|x| x as f32)));
            d.states.extend(e.robot_obs.iter().zip(&e.scene_obs).map(|(r, s)| state_features(r, s)));
        }
        d
    }

    pub fn frames(&self) -> usize {
        self.rel_actions.len()
    }

    pub fn image(&self, frame: usize) -> &[u8] {
        let n = self.size * self.size * 3;
        &self.images[frame * n..(frame + 1) * n]
    }

    /// Per-dimension min and max of the states (for the state mode's min–max normalisation).
    /// The min–max state normaliser of these frames (state mode; saved with every run).
    pub fn state_normalizer(&self) -> MinMaxNormalizer {
        MinMaxNormalizer::fit(self.states.iter().map(|s| s.as_slice()))
            .unwrap_or(MinMaxNormalizer { min: vec![0.0; STATE_DIM], max: vec![0.0; STATE_DIM] })
    }
}

/// Per-frame skill labels z (posterior means tanh(μ)) for every window length ℓ ∈ 8..=16:
/// `z[frame][ℓ − 8]`, as the reference's `add_skills_to_calvin_dataset.py` stores them.
#[derive(Debug, Clone, PartialEq)]
pub struct SkillTable {
    pub min_len: usize,
    pub max_len: usize,
    /// Skill dimension (16 in the reference).
    pub dim: usize,
    /// frames × (max_len − min_len + 1) × dim.
    pub z: Vec<f32>,
}

impl SkillTable {
    pub fn zeros(frames: usize, min_len: usize, max_len: usize, dim: usize) -> SkillTable {
        SkillTable { min_len, max_len, dim, z: vec![0.0; frames * (max_len - min_len + 1) * dim] }
    }

    fn offset(&self, frame: usize, len: usize) -> usize {
        (frame * (self.max_len - self.min_len + 1) + (len - self.min_len)) * self.dim
    }

    pub fn get(&self, frame: usize, len: usize) -> &[f32] {
        let k = self.offset(frame, len);
        &self.z[k..k + self.dim]
    }

    pub fn set(&mut self, frame: usize, len: usize, z: &[f32]) {
        let k = self.offset(frame, len);
        let d = self.dim;
        self.z[k..k + d].copy_from_slice(z);
    }
}

/// Slot i of the padded window [f, f + ℓ): (the frame shown, the frame whose action is used, whether
/// the slot is padding). Padding shows the frame after the window with the last action's gripper
/// command and zero end-effector motion (the caller zeroes it), as the reference pads.
pub fn window_slot(f: usize, l: usize, i: usize) -> (usize, usize, bool) {
    if i < l { (f + i, f + i, false) } else { (f + l, f + l - 1, true) }
}

/// What the DTAMP actor imitates at each milestone.
#[derive(Debug, Clone)]
pub enum ActionSource {
    /// The LMP skill of the Δ-step segment to the next milestone (CALVIN DTAMP).
    Skills(Arc<SkillTable>),
    /// The raw relative action at the milestone frame (DTAMP−LMP; the D4RL variant).
    Raw,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SamplerConfig {
    /// Sequences (DTAMP) or windows (LMP) per batch.
    pub batch: usize,
    /// Milestones per sequence H (start and goal included).
    pub horizon: usize,
    /// Δ ∈ [min_interval, max_interval].
    pub min_interval: usize,
    pub max_interval: usize,
    /// Play-LMP window length ℓ ∈ [lmp_min_len, lmp_max_len].
    pub lmp_min_len: usize,
    pub lmp_max_len: usize,
    pub augment: AugmentConfig,
    /// One augmentation draw per sample instead of the reference's one per time slot.
    pub per_sample: bool,
    /// Image observations (rgb) or min–max-normalised states.
    pub rgb: bool,
}

/// A DTAMP batch: B sequences of H milestone frames at spacing Δ.
#[derive(Debug, Clone, PartialEq)]
pub struct DtampBatch {
    pub b: usize,
    pub h: usize,
    /// rgb: B × H × 3 × S × S augmented, in [−1, 1]; state: B × H × 39 in [−1, 1].
    pub obs: Vec<f32>,
    /// The same frames without augmentation (the decoder's targets); empty in state mode.
    pub target: Vec<f32>,
    /// B × H × A (A = 16 for skills, 7 for raw actions).
    pub actions: Vec<f32>,
    pub action_dim: usize,
    /// Δ of each sequence.
    pub delta: Vec<usize>,
    /// Frame index of every milestone (B × H).
    pub frames: Vec<usize>,
}

/// A Play-LMP batch: B windows of ℓ frames, padded to `lmp_max_len` as in the reference.
#[derive(Debug, Clone, PartialEq)]
pub struct LmpBatch {
    pub b: usize,
    pub t: usize,
    /// B × T × (3 × S × S or 39).
    pub obs: Vec<f32>,
    /// B × (3 × S × S or 39): the frame right after the window.
    pub goal: Vec<f32>,
    /// B × T × 7; padded steps repeat the last action with its 6 motion dims set to 0.
    pub actions: Vec<f32>,
    /// B × T × ROBOT_FEATURES: the min–max-normalised robot features of each slot's frame (the skill
    /// decoder's proprioception, `lmp.decoder_proprio`; cheap, so always filled).
    pub proprio: Vec<f32>,
    pub len: Vec<usize>,
}

pub struct Sampler {
    data: Arc<PlayData>,
    cfg: SamplerConfig,
    seed: u64,
    /// Index of the next batch (the sampler's whole state).
    pub counter: u64,
    state_norm: MinMaxNormalizer,
}

#[derive(Debug, thiserror::Error)]
pub enum SamplerError {
    #[error(
        "no training episode is long enough: need more than {need} frames (H − 1 = {h1} intervals of Δ ≥ {min_interval})"
    )]
    TooShort { need: usize, h1: usize, min_interval: usize },
}

impl Sampler {
    pub fn new(data: Arc<PlayData>, cfg: SamplerConfig, seed: u64) -> Result<Sampler, SamplerError> {
        let need = (cfg.horizon - 1) * cfg.min_interval;
        if !data.episodes.iter().any(|&(_, l)| l > need) {
            return Err(SamplerError::TooShort { need, h1: cfg.horizon - 1, min_interval: cfg.min_interval });
        }
        let state_norm = data.state_normalizer();
        Ok(Sampler { data, cfg, seed, counter: 0, state_norm })
    }

    /// Normalises states with `norm` instead of this data's own statistics (a validation set seen
    /// through the training frames' normaliser).
    pub fn with_state_normalizer(mut self, norm: MinMaxNormalizer) -> Sampler {
        self.state_norm = norm;
        self
    }

    pub fn config(&self) -> &SamplerConfig {
        &self.cfg
    }

    fn batch_rng(&mut self) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(self.counter);
        self.counter += 1;
        rng
    }

    fn obs_dim(&self) -> usize {
        if self.cfg.rgb { 3 * self.data.size * self.data.size } else { STATE_DIM }
    }

    fn write_state(&self, frame: usize, out: &mut [f32]) {
        self.state_norm.apply_into(&self.data.states[frame], out);
    }

    /// Δ bounds and start range of a DTAMP sequence in an episode of `len` frames:
    /// Δ ∈ [min_interval, min(max_interval, ⌊(len − 1) / (H − 1)⌋)], t ∈ [0, len − (H − 1)Δ − 1].
    pub fn interval_bounds(&self, len: usize) -> Option<(usize, usize)> {
        let hi = self.cfg.max_interval.min((len - 1) / (self.cfg.horizon - 1));
        (hi >= self.cfg.min_interval).then_some((self.cfg.min_interval, hi))
    }

    /// The next DTAMP batch (episode uniform per sequence, as the reference's per-chunk sampling).
    pub fn next_dtamp(&mut self, actions: &ActionSource) -> DtampBatch {
        let (frames, delta, mut rng) = self.sequences();
        let (b, h) = (self.cfg.batch, self.cfg.horizon);
        let (adim, acts) = match actions {
            ActionSource::Skills(table) => (
                table.dim,
                frames.iter().enumerate().flat_map(|(i, &f)| table.get(f, delta[i / h]).to_vec()).collect::<Vec<f32>>(),
            ),
            ActionSource::Raw => (7, frames.iter().flat_map(|&f| self.data.rel_actions[f]).collect()),
        };
        let draws = self.draws(&mut rng, b, h);
        let (obs, target) = self.observations(&frames, &draws, h, true);
        DtampBatch { b, h, obs, target, actions: acts, action_dim: adim, delta, frames }
    }

    /// The frame indices (B × H) and Δ of the next batch's sequences, without observations (the
    /// sequences `next_dtamp` would give).
    pub fn next_sequences(&mut self) -> (Vec<usize>, Vec<usize>) {
        let (frames, delta, _) = self.sequences();
        (frames, delta)
    }

    /// The next batch's sequences and its generator (which then draws the augmentation).
    fn sequences(&mut self) -> (Vec<usize>, Vec<usize>, ChaCha8Rng) {
        let mut rng = self.batch_rng();
        let (b, h) = (self.cfg.batch, self.cfg.horizon);
        let eligible: Vec<(usize, usize)> =
            self.data.episodes.iter().copied().filter(|&(_, l)| self.interval_bounds(l).is_some()).collect();
        let mut frames = Vec::with_capacity(b * h);
        let mut delta = Vec::with_capacity(b);
        for _ in 0..b {
            let (start, len) = eligible[rng.random_range(0..eligible.len())];
            let (lo, hi) = self.interval_bounds(len).expect("eligible");
            let d = rng.random_range(lo..=hi);
            let t = rng.random_range(0..len - (h - 1) * d);
            delta.push(d);
            frames.extend((0..h).map(|k| start + t + k * d));
        }
        (frames, delta, rng)
    }

    /// The next Play-LMP batch: windows [t, t + ℓ), goal frame t + ℓ, padded to `lmp_max_len`.
    pub fn next_lmp(&mut self) -> LmpBatch {
        let mut rng = self.batch_rng();
        let (b, tmax) = (self.cfg.batch, self.cfg.lmp_max_len);
        let eligible: Vec<(usize, usize)> =
            self.data.episodes.iter().copied().filter(|&(_, l)| l > self.cfg.lmp_min_len + 1).collect();
        let total: usize = eligible.iter().map(|&(_, l)| l - self.cfg.lmp_min_len - 1).sum();
        let mut frames = Vec::with_capacity(b * tmax);
        let mut goals = Vec::with_capacity(b);
        let mut lens = Vec::with_capacity(b);
        let mut actions = Vec::with_capacity(b * tmax * 7);
        for _ in 0..b {
            // Uniform over time steps t < L − ℓ_min (the reference's index set).
            let mut k = rng.random_range(0..total);
            let &(start, len) = eligible
                .iter()
                .find(|&&(_, l)| {
                    let n = l - self.cfg.lmp_min_len - 1;
                    if k < n {
                        true
                    } else {
                        k -= n;
                        false
                    }
                })
                .expect("index in range");
            let t = k;
            let l = rng.random_range(self.cfg.lmp_min_len..=self.cfg.lmp_max_len.min(len - t - 1));
            for i in 0..tmax {
                // Padded steps repeat the goal image.
                frames.push(if i < l { start + t + i } else { start + t + l });
                let mut a = self.data.rel_actions[start + t + i.min(l - 1)];
                if i >= l {
                    a[..6].fill(0.0);
                }
                actions.extend_from_slice(&a);
            }
            goals.push(start + t + l);
            lens.push(l);
        }
        let draws = self.draws(&mut rng, b, tmax);
        let (obs, _) = self.observations(&frames, &draws, tmax, false);
        let goal_draws: Vec<Draw> = if self.cfg.per_sample {
            (0..b).map(|_| Draw::sample(&self.cfg.augment, &mut rng)).collect()
        } else {
            vec![Draw::sample(&self.cfg.augment, &mut rng); b]
        };
        let (goal, _) = self.observations(&goals, &goal_draws, 1, false);
        let proprio = self.proprioception(&frames);
        LmpBatch { b, t: tmax, obs, goal, actions, proprio, len: lens }
    }

    /// The min–max-normalised robot features of `frames` (frames × ROBOT_FEATURES): what the skill
    /// decoder reads beside the image with `lmp.decoder_proprio`.
    pub fn proprioception(&self, frames: &[usize]) -> Vec<f32> {
        let mut out = vec![0f32; frames.len() * ROBOT_FEATURES];
        for (o, &f) in out.chunks_mut(ROBOT_FEATURES).zip(frames) {
            self.state_norm.robot_obs_into(&self.data.states[f], o);
        }
        out
    }

    /// Unaugmented, padded windows `[f, f + ℓ)` for skill labelling: observations
    /// (B × T × obs) and actions (B × T × 7), padded exactly like `next_lmp`.
    pub fn lmp_windows(&self, windows: &[(usize, usize)]) -> (Vec<f32>, Vec<f32>) {
        let (frames, actions) = self.lmp_window_frames(windows);
        (self.frame_observations(&frames), actions)
    }

    /// The frame index of every slot (B × T) of the padded windows `[f, f + ℓ)` and their actions
    /// (B × T × 7): slots past ℓ show the frame after the window with zero eef action and the last
    /// gripper command, exactly like `next_lmp`.
    pub fn lmp_window_frames(&self, windows: &[(usize, usize)]) -> (Vec<usize>, Vec<f32>) {
        let tmax = self.cfg.lmp_max_len;
        let mut frames = Vec::with_capacity(windows.len() * tmax);
        let mut actions = Vec::with_capacity(windows.len() * tmax * 7);
        for &(f, l) in windows {
            for i in 0..tmax {
                let (frame, action_frame, pad) = window_slot(f, l, i);
                frames.push(frame);
                let mut a = self.data.rel_actions[action_frame];
                if pad {
                    a[..6].fill(0.0);
                }
                actions.extend_from_slice(&a);
            }
        }
        (frames, actions)
    }

    /// Unaugmented observation vectors of `frames` (frames × obs_dim), in parallel.
    pub fn frame_observations(&self, frames: &[usize]) -> Vec<f32> {
        let draws = vec![Draw::IDENTITY; frames.len()];
        self.observations(frames, &draws, 1, false).0
    }

    /// Augmentation draws for B × T images: one per time slot shared by the batch (reference), or
    /// one per image (`per_sample`).
    fn draws(&self, rng: &mut ChaCha8Rng, b: usize, t: usize) -> Vec<Draw> {
        if self.cfg.per_sample {
            (0..b * t).map(|_| Draw::sample(&self.cfg.augment, rng)).collect()
        } else {
            let slots: Vec<Draw> = (0..t).map(|_| Draw::sample(&self.cfg.augment, rng)).collect();
            (0..b * t).map(|i| slots[i % t]).collect()
        }
    }

    /// Observation vectors of `frames` (augmented) and, if asked, unaugmented targets, in parallel.
    fn observations(&self, frames: &[usize], draws: &[Draw], _t: usize, targets: bool) -> (Vec<f32>, Vec<f32>) {
        let dim = self.obs_dim();
        let mut obs = vec![0f32; frames.len() * dim];
        if !self.cfg.rgb {
            for (i, &f) in frames.iter().enumerate() {
                self.write_state(f, &mut obs[i * dim..(i + 1) * dim]);
            }
            return (obs, Vec::new());
        }
        let s = self.data.size;
        obs.par_chunks_mut(dim).zip(frames.par_iter()).zip(draws.par_iter()).for_each_init(
            || vec![0u8; s * s * 3],
            |scratch, ((out, &f), d)| augment_chw(self.data.image(f), s, d, scratch, out),
        );
        let mut target = Vec::new();
        if targets {
            target = vec![0f32; frames.len() * dim];
            target
                .par_chunks_mut(dim)
                .zip(frames.par_iter())
                .for_each(|(out, &f)| normalize_chw(self.data.image(f), s, out));
        }
        (obs, target)
    }
}

/// Builds batches on a background thread, `depth` ahead of the trainer, and accounts the time the
/// trainer spends waiting for them.
pub struct Prefetcher<B: Send + 'static> {
    rx: Receiver<B>,
    _handle: std::thread::JoinHandle<()>,
    waited: Duration,
    started: Instant,
}

impl<B: Send + 'static> Prefetcher<B> {
    pub fn new(depth: usize, mut make: impl FnMut() -> B + Send + 'static) -> Prefetcher<B> {
        let (tx, rx): (SyncSender<B>, Receiver<B>) = sync_channel(depth.max(1));
        let handle = std::thread::Builder::new()
            .name("batch-prefetch".into())
            .spawn(move || while tx.send(make()).is_ok() {})
            .expect("spawn prefetch thread");
        Prefetcher { rx, _handle: handle, waited: Duration::ZERO, started: Instant::now() }
    }

    /// The next batch (blocks only if the producer is behind).
    pub fn next_batch(&mut self) -> B {
        let t0 = Instant::now();
        let b = self.rx.recv().expect("prefetch thread alive");
        self.waited += t0.elapsed();
        b
    }

    /// Fraction of wall time since creation spent waiting for batches.
    pub fn wait_fraction(&self) -> f64 {
        self.waited.as_secs_f64() / self.started.elapsed().as_secs_f64().max(1e-9)
    }
}
