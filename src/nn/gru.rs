//! Stacked (optionally bidirectional) GRUs built from Burn's single-layer `Gru` (PyTorch's
//! `reset_after` formulation). Weights start U(±1/√hidden) like PyTorch's `nn.GRU`.
//! The backward direction runs a second GRU on the time-reversed sequence and re-reverses its
//! outputs; layer l + 1 reads the concatenation of both directions of layer l.

use burn::nn::{Gru, GruConfig, Initializer};
use burn::prelude::*;

#[derive(Module, Debug)]
pub struct StackedGru {
    fwd: Vec<Gru>,
    /// Empty when unidirectional.
    bwd: Vec<Gru>,
    hidden: usize,
}

fn gru(d_in: usize, hidden: usize, device: &Device) -> Gru {
    let k = 1.0 / (hidden as f64).sqrt();
    GruConfig::new(d_in, hidden, true).with_initializer(Initializer::Uniform { min: -k, max: k }).init(device)
}

impl StackedGru {
    pub fn new(d_in: usize, hidden: usize, layers: usize, bidirectional: bool, device: &Device) -> StackedGru {
        let dirs = if bidirectional { 2 } else { 1 };
        let input = |l: usize| if l == 0 { d_in } else { dirs * hidden };
        StackedGru {
            fwd: (0..layers).map(|l| gru(input(l), hidden, device)).collect(),
            bwd: if bidirectional { (0..layers).map(|l| gru(input(l), hidden, device)).collect() } else { vec![] },
            hidden,
        }
    }

    pub fn hidden(&self) -> usize {
        self.hidden
    }

    pub fn layers(&self) -> usize {
        self.fwd.len()
    }

    /// Unidirectional pass over x (B, T, d_in) from per-layer initial states (zeros if `None`).
    /// Returns the last layer's outputs (B, T, hidden) and every layer's final state.
    pub fn forward(&self, x: Tensor<3>, state: Option<&[Tensor<2>]>) -> (Tensor<3>, Vec<Tensor<2>>) {
        assert!(self.bwd.is_empty(), "StackedGru::forward on a bidirectional GRU");
        let [_, t, _] = x.dims();
        let mut h = x;
        let mut finals = Vec::with_capacity(self.fwd.len());
        for (l, layer) in self.fwd.iter().enumerate() {
            h = layer.forward(h, state.map(|s| s[l].clone()));
            finals.push(h.clone().narrow(1, t - 1, 1).squeeze_dim(1));
        }
        (h, finals)
    }

    /// Bidirectional pass: the last layer's forward and backward outputs (B, T, hidden) each, both
    /// in the original time order.
    pub fn forward_bidirectional(&self, x: Tensor<3>) -> (Tensor<3>, Tensor<3>) {
        assert_eq!(self.bwd.len(), self.fwd.len(), "StackedGru::forward_bidirectional on a unidirectional GRU");
        let mut h = x;
        let mut out = None;
        for (f, b) in self.fwd.iter().zip(&self.bwd) {
            let of = f.forward(h.clone(), None);
            let ob = b.forward(h.flip([1]), None).flip([1]);
            h = Tensor::cat(vec![of.clone(), ob.clone()], 2);
            out = Some((of, ob));
        }
        out.expect("at least one layer")
    }
}
