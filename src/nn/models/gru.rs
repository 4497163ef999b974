//! Stacked (optionally bidirectional) GRUs built from Burn's single-layer `Gru` (PyTorch's
//! `reset_after` formulation). Weights start U(±1/√hidden) like PyTorch's `nn.GRU`.
//! The backward direction runs a second GRU on the time-reversed sequence and re-reverses its
//! outputs; layer l + 1 reads the concatenation of both directions of layer l.
//!
//! Sequences (T > 1) on libtorch run as one native `at::gru` call per stack ([`torch_gru`]); the
//! op-by-op loop ([`gru_sequence`]) serves single control steps, other backends, and as the
//! reference the native path is tested against (outputs and every gradient).
//!
//! (Design notes: docs/design.md, "Module notes", `nn/models/gru.rs`.)

use crate::nn::kernels::torch_gru;
use burn::nn::{Gru, GruConfig, Initializer, Linear};
use burn::prelude::*;
use burn::tensor::activation::sigmoid;

/// The three gates' affine maps (update, reset, new) side by side: v ↦ [z | r | n], (·, 3H).
/// Fused into one matmul by concatenating the weights, which copies them: worth it over a sequence,
/// not for a single step (acting), which keeps the three products.
struct Affine3 {
    fused: Option<(Tensor<2>, Option<Tensor<1>>)>,
    parts: [Linear; 3],
}

impl Affine3 {
    fn new(parts: [&Linear; 3], fuse: bool) -> Self {
        let fused = fuse.then(|| {
            let w = Tensor::cat(parts.iter().map(|l| l.weight.val()).collect(), 1);
            let b = parts.iter().map(|l| l.bias.as_ref().map(|p| p.val())).collect::<Option<Vec<_>>>();
            (w, b.map(|b| Tensor::cat(b, 0)))
        });
        Affine3 { fused, parts: parts.map(|l| l.clone()) }
    }

    fn forward(&self, v: Tensor<2>) -> Tensor<2> {
        match &self.fused {
            Some((w, b)) => {
                let y = v.matmul(w.clone());
                match b {
                    Some(b) => y + b.clone().unsqueeze_dim(0),
                    None => y,
                }
            }
            None => Tensor::cat(self.parts.iter().map(|l| l.forward(v.clone())).collect(), 1),
        }
    }
}

/// Burn's `Gru::forward` (reset_after, sigmoid gates, tanh candidate, no clip) over x (B, T, d_in)
/// from h_0 (zeros if `None`): r, z = σ(W_{ir,iz} x + b + W_{hr,hz} h + b),
/// n = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn)), h' = (1 − z) ⊙ n + z ⊙ h. Returns (B, T, hidden).
pub fn gru_sequence(gru: &Gru, x: Tensor<3>, h0: Option<Tensor<2>>) -> Tensor<3> {
    debug_assert!(gru.reset_after && gru.clip.is_none());
    let [b, t, d] = x.dims();
    let h = gru.d_hidden;
    let gates = [&gru.update_gate, &gru.reset_gate, &gru.new_gate];
    let input = Affine3::new(gates.map(|g| &g.input_transform), t > 1);
    let hidden = Affine3::new(gates.map(|g| &g.hidden_transform), t > 1);
    let xp = input.forward(x.reshape([b * t, d])).reshape([b, t, 3 * h]);
    let mut state = h0.unwrap_or_else(|| Tensor::zeros([b, h], &xp.device()));
    let mut outs = Vec::with_capacity(t);
    for s in 0..t {
        let xs = xp.clone().narrow(1, s, 1).reshape([b, 3 * h]);
        let hp = hidden.forward(state.clone());
        let zr = sigmoid(xs.clone().narrow(1, 0, 2 * h) + hp.clone().narrow(1, 0, 2 * h));
        let (z, r) = (zr.clone().narrow(1, 0, h), zr.narrow(1, h, h));
        let n = (xs.narrow(1, 2 * h, h) + r * hp.narrow(1, 2 * h, h)).tanh();
        state = n.clone() + z * (state - n);
        outs.push(state.clone());
    }
    Tensor::stack(outs, 1)
}

#[derive(Module, Debug)]
pub struct StackedGru {
    fwd: Vec<Gru>,
    /// Empty when unidirectional.
    bwd: Vec<Gru>,
    hidden: usize,
    /// Run through [`torch_gru`] (one `at::gru` call) where possible.
    #[module(skip)]
    native: bool,
    /// Tracked unidirectional stacks at least this wide take [`crate::nn::kernels::gru_bptt`]'s
    /// hand-written backward pass ([`torch_gru::BPTT_MIN_HIDDEN`]; tests lower it).
    #[module(skip)]
    bptt_min_hidden: usize,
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
            native: true,
            bptt_min_hidden: torch_gru::BPTT_MIN_HIDDEN,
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
        // One control step (T = 1) is cheaper op by op than re-laying out the weights for at::gru.
        if self.native && x.dims()[1] > 1 {
            let h0 = state.map(|s| Tensor::stack(s.to_vec(), 0));
            if let Some((out, hn)) =
                torch_gru::stacked_gru(&self.layer_order(), false, x.clone(), h0, self.bptt_min_hidden)
            {
                let finals = (0..self.fwd.len()).map(|l| hn.clone().narrow(0, l, 1).squeeze_dim(0)).collect();
                return (out, finals);
            }
        }
        let [_, t, _] = x.dims();
        let mut h = x;
        let mut finals = Vec::with_capacity(self.fwd.len());
        for (l, layer) in self.fwd.iter().enumerate() {
            h = gru_sequence(layer, h, state.map(|s| s[l].clone()));
            finals.push(h.clone().narrow(1, t - 1, 1).squeeze_dim(1));
        }
        (h, finals)
    }

    /// Bidirectional pass: the last layer's forward and backward outputs (B, T, hidden) each, both
    /// in the original time order.
    pub fn forward_bidirectional(&self, x: Tensor<3>) -> (Tensor<3>, Tensor<3>) {
        assert_eq!(self.bwd.len(), self.fwd.len(), "StackedGru::forward_bidirectional on a unidirectional GRU");
        if self.native
            && let Some((out, _)) =
                torch_gru::stacked_gru(&self.layer_order(), true, x.clone(), None, self.bptt_min_hidden)
        {
            let h = self.hidden;
            return (out.clone().narrow(2, 0, h), out.narrow(2, h, h));
        }
        let mut h = x;
        let mut out = None;
        for (f, b) in self.fwd.iter().zip(&self.bwd) {
            let of = gru_sequence(f, h.clone(), None);
            let ob = gru_sequence(b, h.flip([1]), None).flip([1]);
            h = Tensor::cat(vec![of.clone(), ob.clone()], 2);
            out = Some((of, ob));
        }
        out.expect("at least one layer")
    }

    /// The single-layer GRUs in PyTorch's order: layer by layer, the forward before the backward
    /// direction.
    fn layer_order(&self) -> Vec<&Gru> {
        if self.bwd.is_empty() {
            self.fwd.iter().collect()
        } else {
            self.fwd.iter().zip(&self.bwd).flat_map(|(f, b)| [f, b]).collect()
        }
    }

    /// Uses libtorch's native GRU for sequences when the tensors live on libtorch (the default), or
    /// Burn's op-by-op loop ([`gru_sequence`]) when `false`; both compute the same function.
    pub fn with_native(mut self, native: bool) -> Self {
        self.native = native;
        self
    }

    /// Sets the width from which tracked unidirectional passes take the hand-written backward
    /// pass ([`crate::nn::kernels::gru_bptt`]); both paths compute the same function.
    pub fn with_bptt_min_hidden(mut self, hidden: usize) -> Self {
        self.bptt_min_hidden = hidden;
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::device::DeviceSpec;
    use crate::nn::rng::gaussian_like;
    use rand::SeedableRng;

    #[test]
    fn fused_sequence_equals_burns_gru() {
        let device = DeviceSpec::Cpu.device();
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let g = gru(5, 7, &device);
        let x = gaussian_like([3, 4, 5], &device, &mut r);
        let h0 = gaussian_like([3, 7], &device, &mut r);
        for (x, init) in [(x.clone(), None), (x.clone(), Some(h0.clone())), (x.narrow(1, 0, 1), Some(h0))] {
            let want = g.forward(x.clone(), init.clone());
            let got = gru_sequence(&g, x, init);
            let diff = (want - got).abs().max().into_scalar::<f32>();
            assert!(diff < 1e-5, "max |Δ| = {diff}");
        }
    }

    /// The outputs, then the gradients of the input, of every weight and bias and of h_0, after
    /// backpropagating a fixed random projection of the outputs (plus ‖h_n‖² when unidirectional).
    fn outputs_and_grads(gru: &StackedGru, x: Tensor<3>, h0: Option<Vec<Tensor<2>>>, w: &Tensor<3>) -> Vec<Tensor<1>> {
        let x = x.require_grad();
        let (out, finals) = if gru.bwd.is_empty() {
            gru.forward(x.clone(), h0.as_deref())
        } else {
            let (f, b) = gru.forward_bidirectional(x.clone());
            (Tensor::cat(vec![f, b], 2), vec![])
        };
        let mut loss = (out.clone() * w.clone()).sum();
        for f in &finals {
            loss = loss + f.clone().powi_scalar(2).sum();
        }
        let grads = loss.backward();
        let mut got = vec![out.reshape([-1]), x.grad(&grads).expect("input gradient").reshape([-1])];
        for g in gru.fwd.iter().chain(&gru.bwd) {
            for c in [&g.update_gate, &g.reset_gate, &g.new_gate] {
                for lin in [&c.input_transform, &c.hidden_transform] {
                    got.push(lin.weight.val().grad(&grads).expect("weight gradient").reshape([-1]));
                    got.push(lin.bias.as_ref().unwrap().val().grad(&grads).expect("bias gradient"));
                }
            }
        }
        if let Some(h0) = h0 {
            for h in h0 {
                got.push(h.grad(&grads).expect("h0 gradient").reshape([-1]));
            }
        }
        got
    }

    #[test]
    fn native_gru_equals_the_op_by_op_loop_with_gradients() {
        let device = DeviceSpec::Cpu.autodiff();
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for bidirectional in [true, false] {
            let gru = StackedGru::new(5, 6, 3, bidirectional, &device);
            let x = gaussian_like([2, 4, 5], &device, &mut r);
            let h0: Option<Vec<Tensor<2>>> = (!bidirectional)
                .then(|| (0..3).map(|_| gaussian_like([2, 6], &device, &mut r).require_grad()).collect());
            let dirs = if bidirectional { 2 } else { 1 };
            let w = gaussian_like([2, 4, dirs * 6], &device, &mut r);
            let native_path = torch_gru::stacked_gru(&gru.layer_order(), bidirectional, x.clone(), None, usize::MAX);
            assert!(native_path.is_some(), "autodiff libtorch takes the native path");
            let native = outputs_and_grads(&gru.clone().with_native(true), x.clone(), h0.clone(), &w);
            // The hand-written BPTT backward pass (unidirectional only), forced at this width.
            let bptt = outputs_and_grads(&gru.clone().with_bptt_min_hidden(1), x.clone(), h0.clone(), &w);
            let looped = outputs_and_grads(&gru.with_native(false), x, h0, &w);
            assert_eq!(native.len(), looped.len());
            for (path, got) in [("at::gru", native), ("bptt", bptt)] {
                assert_eq!(got.len(), looped.len());
                for (i, (a, b)) in got.into_iter().zip(looped.iter().cloned()).enumerate() {
                    let diff = (a - b).abs().max().into_scalar::<f32>();
                    assert!(diff < 1e-5, "{path}, bidirectional {bidirectional}: tensor {i} differs by {diff}");
                }
            }
        }
        // Inference (no autodiff): the plain at::gru call.
        let device = DeviceSpec::Cpu.device();
        let gru = StackedGru::new(5, 6, 2, false, &device);
        let x = gaussian_like([3, 7, 5], &device, &mut r);
        let grus: Vec<&Gru> = gru.fwd.iter().collect();
        assert!(
            torch_gru::stacked_gru(&grus, false, x.clone(), None, usize::MAX).is_some(),
            "plain libtorch takes the native path"
        );
        let (a, fa) = gru.clone().with_native(true).forward(x.clone(), None);
        let (b, fb) = gru.with_native(false).forward(x, None);
        assert!((a - b).abs().max().into_scalar::<f32>() < 1e-5);
        for (a, b) in fa.into_iter().zip(fb) {
            assert!((a - b).abs().max().into_scalar::<f32>() < 1e-5);
        }
    }
}
