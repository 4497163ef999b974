//! The one place sampler items become network tensors: the play frames of a dataset, the sampler
//! settings for a network configuration, and Play-LMP / DTAMP batches as input tensors (the
//! batcher of burn's examples).

use super::augment::AugmentConfig;
use super::features::state_width_error;
use super::sampler::{PlayData, STATE_DIM, SamplerConfig};
use super::store::{Dataset, read_episode_with};
use crate::nn::config::{NnConfig, ObsMode};
use crate::nn::dtamp::DtampBatch;
use crate::nn::models::lmp::LmpBatch;
use crate::nn::models::perception::Obs;
use anyhow::{Result, bail};
use burn::prelude::*;
use std::path::Path;

/// The frames of the dataset's training episodes (`validation = false`) or validation episodes.
pub fn play_data(data_dir: &Path, ds: &Dataset, validation: bool) -> Result<PlayData> {
    play_data_with(data_dir, ds, validation, true)
}

/// [`play_data`], without the images unless `images` (then `PlayData::image` must not be called).
fn play_data_with(data_dir: &Path, ds: &Dataset, validation: bool, images: bool) -> Result<PlayData> {
    let mut eps = Vec::new();
    for e in ds.meta.episodes.iter().filter(|e| e.validation == validation) {
        eps.push(read_episode_with(data_dir, e.index, images)?);
    }
    Ok(PlayData::from_episodes(&eps))
}

/// The training episodes of the finished dataset in `data_dir`, checked against the networks'
/// image size (`nn_name` names their config in the error).
pub fn open_play_data(data_dir: &Path, nn: &NnConfig, nn_name: &str) -> Result<(Dataset, PlayData)> {
    let ds = Dataset::open(data_dir)?;
    if nn.obs == ObsMode::Rgb && ds.meta.static_size as usize != nn.image_size {
        bail!(
            "{}: images are {} px but the networks expect image_size = {} ({nn_name}); collect with collect.static_size = {}",
            data_dir.display(),
            ds.meta.static_size,
            nn.image_size,
            nn.image_size
        );
    }
    if let Some(e) = (nn.obs == ObsMode::State).then(|| state_width_error(nn.state_dim)).flatten() {
        bail!("{e} ({nn_name})");
    }
    // State-observation networks read no pixels: their training data skips the images.
    let data = play_data_with(data_dir, &ds, false, nn.obs == ObsMode::Rgb)?;
    Ok((ds, data))
}

/// A sampler's Play-LMP batch as the networks' input tensors.
pub fn lmp_tensors(b: super::sampler::LmpBatch, nn: &NnConfig, dev: &Device) -> LmpBatch {
    LmpBatch {
        obs: obs_tensor(b.obs, b.b, b.t, nn, dev),
        actions: Tensor::from_data(TensorData::new(b.actions, [b.b, b.t, 7]), dev),
        goal: obs_tensor(b.goal, b.b, 1, nn, dev),
        mask: nn.lmp.mask_padding.then(|| {
            let m: Vec<f32> =
                b.len.iter().flat_map(|&l| (0..b.t).map(move |i| if i < l { 1.0 } else { 0.0 })).collect();
            Tensor::from_data(TensorData::new(m, [b.b, b.t]), dev)
        }),
        proprio: nn
            .skill_decoder_proprio()
            .then(|| Tensor::from_data(TensorData::new(b.proprio, [b.b, b.t, nn.proprio_dim]), dev)),
    }
}

/// A sampler's DTAMP batch as the networks' input tensors (Δ scaled by Δ_max for the U-Net).
pub fn dtamp_tensors(b: super::sampler::DtampBatch, nn: &NnConfig, dev: &Device) -> DtampBatch {
    let delta_max = nn.diffusion.delta_max as f32;
    DtampBatch {
        obs: obs_tensor(b.obs, b.b, b.h, nn, dev),
        target: (nn.obs == ObsMode::Rgb)
            .then(|| Tensor::from_data(TensorData::new(b.target, [b.b, b.h, 3, nn.image_size, nn.image_size]), dev)),
        actions: Tensor::from_data(TensorData::new(b.actions, [b.b, b.h, b.action_dim]), dev),
        delta: Some(Tensor::from_data(
            TensorData::new(b.delta.iter().map(|&d| d as f32 / delta_max).collect::<Vec<f32>>(), [b.b]),
            dev,
        )),
    }
}

/// Observation vectors of B × T frames as the networks' input tensor.
pub fn obs_tensor(v: Vec<f32>, b: usize, t: usize, nn: &NnConfig, device: &Device) -> Obs {
    match nn.obs {
        ObsMode::Rgb => {
            let s = nn.image_size;
            Obs::Rgb(Tensor::from_data(TensorData::new(v, [b, t, 3, s, s]), device))
        }
        ObsMode::State => {
            // Networks of `state_dim` < STATE_DIM read each frame's leading features only.
            let d = nn.state_dim;
            let v = if d == STATE_DIM { v } else { v.chunks(STATE_DIM).flat_map(|r| &r[..d]).copied().collect() };
            Obs::State(Tensor::from_data(TensorData::new(v, [b, t, d]), device))
        }
    }
}

/// The sampler settings for the networks' configuration.
pub fn sampler_config(nn: &NnConfig, batch: usize) -> SamplerConfig {
    SamplerConfig {
        batch,
        horizon: nn.diffusion.horizon,
        // Δ is the length of the skill that reaches the next milestone, so it cannot exceed the
        // LMP window (reference: Δ ∈ [8, 16] = the skill lengths; `dtamp.skill_interval`: Δ = 16).
        min_interval: if nn.dtamp.skill_interval {
            nn.diffusion.delta_max.min(nn.lmp.window)
        } else {
            8.min(nn.diffusion.delta_max.min(nn.lmp.window))
        },
        max_interval: nn.diffusion.delta_max.min(nn.lmp.window),
        lmp_min_len: 8.min(nn.lmp.window),
        lmp_max_len: nn.lmp.window,
        augment: if nn.obs == ObsMode::Rgb {
            AugmentConfig::reference(nn.image_size as u32)
        } else {
            AugmentConfig::NONE
        },
        per_sample: false,
        rgb: nn.obs == ObsMode::Rgb,
    }
}
