//! The planner on frozen encoders: every frame of a play-data set encoded once into its milestone
//! code g(s) = [g^a ; g^c] (or, with `diffusion.space = "state"`, taken as its normalised state), and
//! one diffusion update of ε_θ on sequences of those rows. Used by the planner-only training stage
//! (`train.planner_steps`) and by `dtamp probe-planner`.

use crate::agent::to_vec;
use crate::data::batch::obs_tensor;
use crate::data::sampler::Sampler;
use crate::nn::config::{DiffusionConfig, NnConfig};
use crate::nn::diffusion::planner::Planner;
use crate::nn::dtamp::Dtamp;
use crate::nn::trainer::Trainer;
use anyhow::{Result, bail};
use burn::prelude::*;
use rand::Rng;

/// The planner's rows for every frame of a play-data set (frames × `NnConfig::plan_dim`), made once.
pub struct Codes {
    g: Vec<f32>,
    dim: usize,
}

impl Codes {
    /// Encodes frames `0 … frames − 1` of `sampler`'s data with `model`'s (frozen) goal encoders
    /// (state space: their normalised states as they are).
    pub fn encode(model: &Dtamp, nn: &NnConfig, sampler: &Sampler, frames: usize, device: &Device) -> Result<Codes> {
        let dim = nn.plan_dim();
        let mut g = Vec::with_capacity(frames * dim);
        let mut chunk = Vec::with_capacity(256);
        for start in (0..frames).step_by(256) {
            chunk.clear();
            chunk.extend(start..(start + 256).min(frames));
            let obs = obs_tensor(sampler.frame_observations(&chunk), chunk.len(), 1, nn, device);
            g.extend(to_vec(model.plan_rows(&obs).squeeze_dim::<2>(1))?);
        }
        Ok(Codes { g, dim })
    }

    /// The code of one frame.
    pub fn get(&self, frame: usize) -> &[f32] {
        &self.g[frame * self.dim..(frame + 1) * self.dim]
    }

    /// Codes of `frames` (B × H) as a (B, H, D) tensor.
    pub fn gather(&self, frames: &[usize], h: usize, device: &Device) -> Tensor<3> {
        let v: Vec<f32> = frames.iter().flat_map(|&f| self.get(f).iter().copied()).collect();
        Tensor::from_data(TensorData::new(v, [frames.len() / h, h, self.dim]), device)
    }
}

/// Δ/Δ_max of each sequence, the planner's condition.
fn delta_tensor(delta: &[usize], delta_max: usize, device: &Device) -> Tensor<1> {
    let v: Vec<f32> = delta.iter().map(|&d| d as f32 / delta_max as f32).collect();
    Tensor::from_data(TensorData::new(v, [delta.len()]), device)
}

/// Goal padding (`diffusion.goal_padding`): each sequence of `h` frames in `frames` (B × h) keeps
/// its first k + 1 frames, k ~ U{1 … h−1}, and repeats frame k in the rows after it. Returns each k.
pub fn pad_to_goal(frames: &mut [usize], h: usize, rng: &mut impl Rng) -> Vec<usize> {
    frames
        .chunks_mut(h)
        .map(|seq| {
            let k = rng.random_range(1..h);
            let goal = seq[k];
            seq[k..].fill(goal);
            k
        })
        .collect()
}

/// ε_θ's condition for sequences of `h` rows reaching their goal at rows `goal_rows` with
/// intervals `delta`: k/(H−1) with `diffusion.length_condition`, else Δ/Δ_max.
pub fn condition_tensor(
    diffusion: &DiffusionConfig,
    delta: &[usize],
    goal_rows: &[usize],
    h: usize,
    device: &Device,
) -> Tensor<1> {
    if diffusion.length_condition {
        delta_tensor(goal_rows, h - 1, device)
    } else {
        delta_tensor(delta, diffusion.delta_max, device)
    }
}

/// One planner-only update on the next batch of `sampler`'s sequences, their codes looked up in
/// `codes`; returns the diffusion loss (plus the length head's cross-entropy with
/// `diffusion.length_condition`; an error names a non-finite one before any weight moves).
pub fn planner_update(
    trainer: &mut Trainer<Planner>,
    codes: &Codes,
    sampler: &mut Sampler,
    diffusion: &DiffusionConfig,
    rng: &mut impl Rng,
    device: &Device,
) -> Result<f64> {
    let (mut frames, deltas) = sampler.next_sequences();
    let h = trainer.model.horizon();
    let goal_rows = if diffusion.goal_padding { pad_to_goal(&mut frames, h, rng) } else { vec![h - 1; deltas.len()] };
    let g = codes.gather(&frames, h, device);
    let cond = condition_tensor(diffusion, &deltas, &goal_rows, h, device);
    let mut loss = trainer.model.loss(g.clone(), Some(cond), rng)?;
    if let Some(length) = trainer.model.length_loss(g, &goal_rows) {
        loss = loss + length;
    }
    let v = loss.clone().into_scalar::<f32>() as f64;
    if !v.is_finite() {
        bail!("planner update {}: the diffusion loss is {v}", trainer.updates);
    }
    trainer.apply(loss);
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::{condition_tensor, pad_to_goal};
    use crate::nn::config::NnConfig;
    use crate::nn::device::DeviceSpec;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_condition_is_the_goal_row_with_length_conditioning_and_delta_without() {
        let device = DeviceSpec::Cpu.device();
        let mut d = NnConfig::state().diffusion;
        d.length_condition = false;
        let v = |d: &crate::nn::config::DiffusionConfig| {
            condition_tensor(d, &[16, 8], &[3, 15], 16, &device).into_data().try_to_vec::<f32>().unwrap()
        };
        assert_eq!(v(&d), vec![1.0, 0.5]);
        d.length_condition = true;
        assert_eq!(v(&d), vec![3.0 / 15.0, 1.0]);
    }

    #[test]
    fn goal_padding_keeps_a_prefix_and_repeats_its_last_frame() {
        let h = 16;
        let mut frames: Vec<usize> = (0..64 * h).collect();
        let ks = pad_to_goal(&mut frames, h, &mut ChaCha8Rng::seed_from_u64(3));
        let mut kept = std::collections::BTreeSet::new();
        for (i, seq) in frames.chunks(h).enumerate() {
            let k = seq.iter().position(|&f| f == seq[h - 1]).unwrap();
            assert_eq!(k, ks[i], "sequence {i}: returned k");
            assert!(k >= 1, "sequence {i} kept no interval: {seq:?}");
            assert!(seq[..=k].iter().enumerate().all(|(j, &f)| f == i * h + j), "prefix changed: {seq:?}");
            assert!(seq[k..].iter().all(|&f| f == i * h + k), "rows after k are not frame k: {seq:?}");
            kept.insert(k);
        }
        assert!(kept.len() > 8, "k is not spread over 1 … H−1: {kept:?}");
    }
}
