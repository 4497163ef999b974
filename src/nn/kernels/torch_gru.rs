//! A whole stacked GRU as one call to libtorch's native `at::gru`, and, under autodiff, as one
//! Burn graph node whose backward pass is libtorch's own autograd through that call.
//!
//! Why: a GRU step is a dozen tiny tensor ops, and through Burn's dispatch + autodiff layers each
//! op costs tens of µs forward and more backward, so a 16-step, 4-layer bidirectional GRU spent
//! most of a Play-LMP update in per-op overhead (`dtamp bench nn`). `at::gru` runs the same
//! recurrence (PyTorch's `reset_after` equations, which Burn's `Gru` also uses) in C++.
//!
//! (Design notes: docs/design.md, "Module notes", `nn/kernels/torch_gru.rs`.)

use crate::nn::kernels::gru_bptt;
use crate::nn::kernels::gru_layout::{Layout, flatten, theta_sizes};
use crate::nn::kernels::torch_op::{self, Input};
use burn::nn::Gru;
use burn::prelude::*;

/// PyTorch's flat weight list [w_ih, w_hh, b_ih, b_hh] per layer and direction (gate rows ordered
/// reset, update, new) as views of θ.
fn torch_weights(theta: &tch::Tensor, l: Layout) -> Vec<tch::Tensor> {
    let h = l.hidden as i64;
    // One split (its backward is one concatenation; a narrow per piece would write a θ-sized
    // zero gradient per piece).
    let pieces = theta.split_with_sizes(theta_sizes(l), 0);
    let mut out = Vec::with_capacity(4 * l.layers * l.dirs());
    for (i, p) in pieces.chunks(12).enumerate() {
        let d = l.input(i / l.dirs()) as i64;
        let [wz, wr, wn] = [0, 1, 2].map(|j| p[j].view([d, h]));
        let [uz, ur, un] = [3, 4, 5].map(|j| p[j].view([h, h]));
        out.push(tch::Tensor::cat(&[wr, wz, wn], 1).tr().contiguous());
        out.push(tch::Tensor::cat(&[ur, uz, un], 1).tr().contiguous());
        out.push(tch::Tensor::cat(&[&p[7], &p[6], &p[8]], 0));
        out.push(tch::Tensor::cat(&[&p[10], &p[9], &p[11]], 0));
    }
    out
}

/// `at::gru` on x (B, T, d_in) from h_0 (layers·dirs, B, H); returns [output (B, T, dirs·H)
/// flattened ; h_n flattened] as one vector, so that one graph node carries both.
/// `train` only matters to cuDNN, which keeps what its backward pass needs in training mode.
fn run(x: &tch::Tensor, h0: &tch::Tensor, theta: &tch::Tensor, l: Layout, train: bool) -> tch::Tensor {
    let weights = torch_weights(theta, l);
    let (out, hn) = x.gru(h0, &weights, true, l.layers as i64, 0.0, train, l.bidirectional, true);
    tch::Tensor::cat(&[out.reshape([-1]), hn.reshape([-1])], 0)
}

/// Unidirectional stacks at least this wide train through [`gru_bptt`] (its hand-written backward
/// pass batches the weight gradients; narrower stacks gain nothing from it).
pub const BPTT_MIN_HIDDEN: usize = 1024;

/// The stacked GRU `grus` (layer-major, forward before backward direction) over x (B, T, d_in)
/// from h_0 (layers·dirs, B, H): (outputs of the last layer (B, T, dirs·H), h_n (layers·dirs, B,
/// H)). Tracked unidirectional stacks of width ≥ `bptt_min_hidden` run [`gru_bptt`], the rest
/// `at::gru`. `None` when the tensors do not live on libtorch (the caller then loops op by op).
pub fn stacked_gru(
    grus: &[&Gru],
    bidirectional: bool,
    x: Tensor<3>,
    h0: Option<Tensor<3>>,
    bptt_min_hidden: usize,
) -> Option<(Tensor<3>, Tensor<3>)> {
    let [b, t, d_in] = x.dims();
    let hidden = grus.first()?.d_hidden;
    let dirs = if bidirectional { 2 } else { 1 };
    let l = Layout { d_in, hidden, layers: grus.len() / dirs, bidirectional };
    let h0 = h0.unwrap_or_else(|| Tensor::zeros([l.layers * dirs, b, hidden], &x.device()));
    if !bidirectional && hidden >= bptt_min_hidden && x.is_autodiff() {
        return gru_bptt::stacked_gru_bptt(grus, x, h0);
    }
    let theta = flatten(grus);
    let n_out = b * t * dirs * hidden;
    let flat: Tensor<1> = torch_op::call([Input::new(x), Input::new(h0), Input::new(theta)], |t, train| {
        run(&t[0], &t[1], &t[2], l, train)
    })?;
    let out = flat.clone().narrow(0, 0, n_out).reshape([b, t, dirs * hidden]);
    let hn = flat.narrow(0, n_out, l.layers * dirs * b * hidden).reshape([l.layers * dirs, b, hidden]);
    Some((out, hn))
}
