//! Perception: the per-frame state embedding every network starts from (reference §2.1, §6).
//!
//! - rgb: conv stack (no padding, ReLU) → spatial softmax (expected (row, col) of each channel on a
//!   linspace(−1, 1) grid, interleaved per channel) → MLP 2C → Hs → Hs → out_dim → L2 normalisation.
//! - state: the identity on the min–max-normalised state vector (no CNN).
//!
//! Each network owns a private copy (the actor, the critic, and the three LMP networks).

use crate::nn::config::{NnConfig, ObsMode, PerceptionConfig};
use crate::nn::mlp::{Mlp, l2_normalize};
use crate::nn::native_conv::{self, Activation};
use crate::sim::env::ROBOT_OBS_DIM;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;
use burn::tensor::activation::softmax;

/// A batch of observation sequences.
#[derive(Debug, Clone)]
pub enum Obs {
    /// (B, T, 3, S, S) images scaled to [−1, 1].
    Rgb(Tensor<5>),
    /// (B, T, state_dim) states min–max normalised to [−1, 1].
    State(Tensor<3>),
}

impl Obs {
    /// (B, T).
    pub fn batch_time(&self) -> [usize; 2] {
        match self {
            Obs::Rgb(x) => {
                let [b, t, ..] = x.dims();
                [b, t]
            }
            Obs::State(x) => {
                let [b, t, _] = x.dims();
                [b, t]
            }
        }
    }

    /// The frames `start..start+len` of every sequence.
    pub fn narrow_time(&self, start: usize, len: usize) -> Obs {
        match self {
            Obs::Rgb(x) => Obs::Rgb(x.clone().narrow(1, start, len)),
            Obs::State(x) => Obs::State(x.clone().narrow(1, start, len)),
        }
    }

    pub fn device(&self) -> Device {
        match self {
            Obs::Rgb(x) => x.device(),
            Obs::State(x) => x.device(),
        }
    }
}

/// Per-dimension min–max normalisation of state vectors to [−1, 1] (reference §6), from dataset
/// statistics. Dimensions that never vary map to 0.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MinMaxNormalizer {
    pub min: Vec<f32>,
    pub max: Vec<f32>,
}

impl MinMaxNormalizer {
    /// Statistics of `rows` (each of the same length); `None` if there are none.
    pub fn fit<'a>(rows: impl IntoIterator<Item = &'a [f32]>) -> Option<MinMaxNormalizer> {
        let mut it = rows.into_iter();
        let first = it.next()?;
        let (mut min, mut max) = (first.to_vec(), first.to_vec());
        for r in it {
            assert_eq!(r.len(), min.len(), "state rows of different lengths");
            for (i, &v) in r.iter().enumerate() {
                min[i] = min[i].min(v);
                max[i] = max[i].max(v);
            }
        }
        Some(MinMaxNormalizer { min, max })
    }

    /// 2 (x − min) / (max − min) − 1 per dimension (0 where the range is below 1e−9).
    pub fn apply(&self, x: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0; x.len()];
        self.apply_into(x, &mut out);
        out
    }

    /// The normalised robot_obs part of a robot_obs ‖ scene_obs state (its first ROBOT_OBS_DIM
    /// entries, scaled with their own statistics) into `out` (ROBOT_OBS_DIM long).
    pub fn robot_obs_into(&self, state: &[f32], out: &mut [f32]) {
        self.apply_into(&state[..ROBOT_OBS_DIM], &mut out[..ROBOT_OBS_DIM]);
    }

    /// [`apply`](Self::apply) into a caller's buffer (no allocation).
    pub fn apply_into(&self, x: &[f32], out: &mut [f32]) {
        for (o, (&v, (&lo, &hi))) in out.iter_mut().zip(x.iter().zip(self.min.iter().zip(&self.max))) {
            let span = hi - lo;
            *o = if span > 1e-9 { 2.0 * (v - lo) / span - 1.0 } else { 0.0 };
        }
    }
}

#[derive(Module, Debug)]
pub struct Perception {
    convs: Vec<Conv2d>,
    /// `None` in state mode (identity).
    mlp: Option<Mlp>,
    /// Side of the last feature map (spatial-softmax grid).
    feature_size: usize,
    out_dim: usize,
}

impl Perception {
    /// The perception for `nn.obs`, with `hidden` = Hs (512 in DTAMP, `lmp.perception_hidden` in LMP).
    pub fn new(nn: &NnConfig, hidden: usize, device: &Device) -> Perception {
        match nn.obs {
            ObsMode::Rgb => Perception::cnn(&nn.perception, hidden, nn.image_size, device),
            ObsMode::State => Perception { convs: vec![], mlp: None, feature_size: 0, out_dim: nn.state_dim },
        }
    }

    fn cnn(cfg: &PerceptionConfig, hidden: usize, image_size: usize, device: &Device) -> Perception {
        let feature_size = cfg.feature_size(image_size).expect("validated perception config");
        let mut c_in = 3;
        let convs = cfg
            .channels
            .iter()
            .zip(cfg.kernels.iter().zip(&cfg.strides))
            .map(|(&c_out, (&k, &s))| {
                let conv = Conv2dConfig::new([c_in, c_out], [k, k]).with_stride([s, s]).init(device);
                c_in = c_out;
                conv
            })
            .collect();
        let mlp = Mlp::new(2 * c_in, &[hidden, hidden], cfg.out_dim, false, device);
        Perception { convs, mlp: Some(mlp), feature_size, out_dim: cfg.out_dim }
    }

    pub fn out_dim(&self) -> usize {
        self.out_dim
    }

    /// (B, T, …) observations → (B, T, out_dim) embeddings.
    pub fn forward(&self, obs: &Obs) -> Tensor<3> {
        match (obs, &self.mlp) {
            (Obs::State(x), None) => x.clone(),
            (Obs::Rgb(x), Some(mlp)) => {
                let [b, t, c, h, w] = x.dims();
                let mut f = x.clone().reshape([b * t, c, h, w]);
                for conv in &self.convs {
                    f = native_conv::conv2d(conv, f, Activation::Relu);
                }
                let e = l2_normalize(mlp.forward(spatial_softmax(f)));
                e.reshape([b, t, self.out_dim])
            }
            (Obs::Rgb(_), None) => panic!("state-mode perception given images"),
            (Obs::State(_), Some(_)) => panic!("rgb-mode perception given state vectors"),
        }
    }
}

/// (N, C, h, w) → (N, 2C): per channel, softmax over the h·w positions, then the expected
/// (row, col) coordinate on linspace(−1, 1) grids ('ij' order), interleaved per channel.
pub fn spatial_softmax(features: Tensor<4>) -> Tensor<2> {
    let [n, c, h, w] = features.dims();
    let lin = |m: usize, i: usize| if m == 1 { 0.0 } else { -1.0 + 2.0 * i as f32 / (m - 1) as f32 };
    let mut grid = Vec::with_capacity(h * w * 2);
    for i in 0..h {
        for j in 0..w {
            grid.push(lin(h, i));
            grid.push(lin(w, j));
        }
    }
    let grid = Tensor::<2>::from_data(TensorData::new(grid, [h * w, 2]), &features.device());
    let p = softmax(features.reshape([n * c, h * w]), 1);
    p.matmul(grid).reshape([n, 2 * c])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_max_maps_the_data_range_to_plus_minus_one() {
        let rows = [vec![0.0f32, 5.0, 1.0], vec![2.0, -5.0, 1.0], vec![1.0, 0.0, 1.0]];
        let n = MinMaxNormalizer::fit(rows.iter().map(|r| r.as_slice())).unwrap();
        assert_eq!(n.apply(&rows[0]), vec![-1.0, 1.0, 0.0]);
        assert_eq!(n.apply(&rows[1]), vec![1.0, -1.0, 0.0]);
        assert_eq!(n.apply(&rows[2]), vec![0.0, 0.0, 0.0]);
        assert!(MinMaxNormalizer::fit(std::iter::empty()).is_none());
    }
}
