//! The weight layout shared by the native GRU paths (`torch_gru`, `gru_bptt`): a stack's shape and
//! its weights flattened into one vector θ.

use burn::nn::Gru;
use burn::prelude::*;

/// The shape of a stack: `layers` × `dirs` GRUs of width `hidden`, the first reading `d_in`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Layout {
    pub d_in: usize,
    pub hidden: usize,
    pub layers: usize,
    pub bidirectional: bool,
}

impl Layout {
    pub fn dirs(&self) -> usize {
        if self.bidirectional { 2 } else { 1 }
    }

    /// The input width of `layer`.
    pub fn input(&self, layer: usize) -> usize {
        if layer == 0 { self.d_in } else { self.dirs() * self.hidden }
    }
}

/// θ: for each layer, for each direction, the three input weights (d, H) (update, reset, new, as
/// Burn stores them), the three hidden weights (H, H), the three input biases and the three hidden
/// biases, each flattened, concatenated into one vector.
pub(crate) fn flatten(grus: &[&Gru]) -> Tensor<1> {
    let mut parts = Vec::with_capacity(12 * grus.len());
    for g in grus {
        let gates = [&g.update_gate, &g.reset_gate, &g.new_gate];
        for w in gates
            .map(|c| c.input_transform.weight.val())
            .into_iter()
            .chain(gates.map(|c| c.hidden_transform.weight.val()))
        {
            let n = w.shape().num_elements();
            parts.push(w.reshape([n]));
        }
        for lin in gates.map(|c| &c.input_transform).into_iter().chain(gates.map(|c| &c.hidden_transform)) {
            let b = lin.bias.as_ref().expect("GRU gates have biases").val();
            parts.push(b);
        }
    }
    Tensor::cat(parts, 0)
}

/// The sizes of θ's pieces (see [`flatten`]): 12 per layer and direction.
pub(crate) fn theta_sizes(l: Layout) -> Vec<i64> {
    let h = l.hidden as i64;
    (0..l.layers)
        .flat_map(|layer| {
            let d = l.input(layer) as i64;
            (0..l.dirs()).flat_map(move |_| [[d * h; 3], [h * h; 3], [h; 3], [h; 3]].into_iter().flatten())
        })
        .collect()
}
