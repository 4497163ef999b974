//! Image decoder Dec(g_k) (reference §2.5, rgb mode only): Linear D → fc_dim with no activation,
//! reshape to fc_dim × 1 × 1, then transposed convs without padding (ReLU between, tanh last).
//! Trained by MSE against the unaugmented frames; used to visualise milestones.

use crate::nn::config::NnConfig;
use crate::nn::kernels::native_conv::{self, Activation};
use burn::nn::conv::{ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;

#[derive(Module, Debug)]
pub struct ImageDecoder {
    fc: Linear,
    deconvs: Vec<ConvTranspose2d>,
    fc_dim: usize,
}

impl ImageDecoder {
    pub fn new(nn: &NnConfig, device: &Device) -> ImageDecoder {
        let d = &nn.decoder;
        let mut c_in = d.fc_dim;
        let deconvs = d
            .channels
            .iter()
            .zip(d.kernels.iter().zip(&d.strides))
            .map(|(&c_out, (&k, &s))| {
                let layer = ConvTranspose2dConfig::new([c_in, c_out], [k, k]).with_stride([s, s]).init(device);
                c_in = c_out;
                layer
            })
            .collect();
        ImageDecoder { fc: LinearConfig::new(nn.goal_dim, d.fc_dim).init(device), deconvs, fc_dim: d.fc_dim }
    }

    /// (N, D) milestones → (N, 3, S, S) images in [−1, 1].
    pub fn forward(&self, g: Tensor<2>) -> Tensor<4> {
        let [n, _] = g.dims();
        let mut x = self.fc.forward(g).reshape([n, self.fc_dim, 1, 1]);
        let last = self.deconvs.len() - 1;
        for (i, layer) in self.deconvs.iter().enumerate() {
            x = native_conv::conv_transpose2d(layer, x, if i < last { Activation::Relu } else { Activation::Tanh });
        }
        x
    }
}
