//! The one MLP builder: Linear → [LayerNorm] → ReLU for each hidden layer, then a plain Linear.
//! Every fully connected stack in DTAMP and Play-LMP is one of these.

use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

#[derive(Module, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
    /// One per hidden layer when layer-normalised, else empty.
    norms: Vec<LayerNorm>,
}

impl Mlp {
    /// `d_in → hidden[0] → … → hidden[last] → d_out`.
    pub fn new(d_in: usize, hidden: &[usize], d_out: usize, layer_norm: bool, device: &Device) -> Mlp {
        let widths: Vec<usize> = std::iter::once(d_in).chain(hidden.iter().copied()).chain([d_out]).collect();
        let layers = widths.windows(2).map(|w| LinearConfig::new(w[0], w[1]).init(device)).collect();
        let norms =
            if layer_norm { hidden.iter().map(|&h| LayerNormConfig::new(h).init(device)).collect() } else { vec![] };
        Mlp { layers, norms }
    }

    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let last = self.layers.len() - 1;
        let mut x = x;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                if let Some(norm) = self.norms.get(i) {
                    x = norm.forward(x);
                }
                x = relu(x);
            }
        }
        x
    }
}

/// x / max(‖x‖₂, 1e-12) over the last dimension (PyTorch's `F.normalize`).
pub fn l2_normalize<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let norm = x.clone().powi_scalar(2).sum_dim(D - 1).sqrt().clamp_min(1e-12);
    x / norm
}
