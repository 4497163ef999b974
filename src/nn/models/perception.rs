//! Perception: the per-frame state embedding every network starts from (reference §2.1, §6).
//!
//! - rgb: conv stack (no padding, ReLU) → spatial softmax (expected (row, col) of each channel on a
//!   linspace(−1, 1) grid, interleaved per channel) → MLP 2C → Hs → Hs → out_dim → L2 normalisation.
//! - state: the identity on the min–max-normalised state vector (no CNN).
//!
//! Each network owns a private copy (the actor, the critic, and the three LMP networks).

use crate::nn::config::{NnConfig, ObsMode, PerceptionConfig};
use crate::nn::kernels::native_conv::{self, Activation};
use crate::nn::models::mlp::{Mlp, l2_normalize};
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

    /// (B·T, 1, …) frames regrouped as B sequences of T frames (B, T, …).
    pub fn into_sequences(self, b: usize, t: usize) -> Obs {
        match self {
            Obs::Rgb(x) => {
                let [_, _, c, h, w] = x.dims();
                Obs::Rgb(x.reshape([b, t, c, h, w]))
            }
            Obs::State(x) => {
                let [_, _, d] = x.dims();
                Obs::State(x.reshape([b, t, d]))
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
