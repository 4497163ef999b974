//! A whole stacked GRU as one call to libtorch's native `at::gru`, and, under autodiff, as one
//! Burn graph node whose backward pass is libtorch's own autograd through that call.
//!
//! Why: a GRU step is a dozen tiny tensor ops, and through Burn's dispatch + autodiff layers each
//! op costs tens of µs forward and more backward, so a 16-step, 4-layer bidirectional GRU spent
//! most of a Play-LMP update in per-op overhead (`dtamp bench nn`). `at::gru` runs the same
//! recurrence (PyTorch's `reset_after` equations, which Burn's `Gru` also uses) in C++.
//!
//! How: the weights stay in Burn's `Gru` modules (checkpoints unchanged). Per call they are
//! flattened into one vector θ (Burn's own autodiff routes θ's gradient back to each `Linear`);
//! the custom node's parents are (x, h_0, θ). Its forward rebuilds PyTorch's weight layout from
//! detached libtorch aliases of θ that require grad, runs `at::gru` with libtorch's autograd
//! recording, and keeps that tape as the node's state; its backward runs the tape once with the
//! incoming gradient and hands d x, d h_0, d θ back to Burn. Without autodiff (inference) it is a
//! plain `at::gru` call. Any other backend gets `None` and the caller uses the op-by-op loop.

#![allow(deprecated)] // burn-tch is marked deprecated upstream; it is our backend (see nn::device).

use burn::nn::Gru;
use burn::prelude::*;
use burn_autodiff::Autodiff;
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops, OpsKind};
use burn_backend::{AutodiffBackend, BackendTypes};
use burn_tch::{LibTorch, TchTensor};
use std::sync::{Arc, Mutex};

type Ad = Autodiff<LibTorch>;
type AdTensor = <Ad as BackendTypes>::FloatTensorPrimitive;

/// The shape of a stack: `layers` × `dirs` GRUs of width `hidden`, the first reading `d_in`.
#[derive(Debug, Clone, Copy)]
struct Layout {
    d_in: usize,
    hidden: usize,
    layers: usize,
    bidirectional: bool,
}

impl Layout {
    fn dirs(&self) -> usize {
        if self.bidirectional { 2 } else { 1 }
    }

    fn input(&self, layer: usize) -> usize {
        if layer == 0 { self.d_in } else { self.dirs() * self.hidden }
    }
}

/// θ: for each layer, for each direction, the three input weights (d, H) (update, reset, new, as
/// Burn stores them), the three hidden weights (H, H), the three input biases and the three hidden
/// biases, each flattened, concatenated into one vector.
fn flatten(grus: &[&Gru]) -> Tensor<1> {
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

/// PyTorch's flat weight list [w_ih, w_hh, b_ih, b_hh] per layer and direction (gate rows ordered
/// reset, update, new) as views of θ.
fn torch_weights(theta: &tch::Tensor, l: Layout) -> Vec<tch::Tensor> {
    let h = l.hidden as i64;
    // One split (its backward is one concatenation; a narrow per piece would write a θ-sized
    // zero gradient per piece).
    let sizes: Vec<i64> = (0..l.layers)
        .flat_map(|layer| {
            let d = l.input(layer) as i64;
            (0..l.dirs()).flat_map(move |_| [[d * h; 3], [h * h; 3], [h; 3], [h; 3]].into_iter().flatten())
        })
        .collect();
    let pieces = theta.split_with_sizes(&sizes, 0);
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

/// The recorded libtorch tape of one forward call: the leaves standing for (x, h_0, θ) (those
/// Burn tracks) and the output they produced.
struct Tape {
    leaves: [Option<tch::Tensor>; 3],
    out: tch::Tensor,
    /// Burn's handles of the inputs, held so Burn never reuses their buffers in place while the
    /// tape still reads them.
    _inputs: Vec<TchTensor>,
}

#[derive(Clone)]
struct TapeState(Arc<Mutex<Option<Tape>>>);

impl std::fmt::Debug for TapeState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TapeState")
    }
}

#[derive(Debug)]
struct TorchGruBackward;

impl Backward<LibTorch, 3> for TorchGruBackward {
    type State = TapeState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<LibTorch>(&ops.node);
        let tape = ops.state.0.lock().expect("GRU tape lock").take().expect("GRU tape used once");
        let wanted: Vec<(usize, burn_autodiff::NodeId)> =
            ops.parents.iter().enumerate().filter_map(|(i, p)| p.as_ref().map(|p| (i, p.id))).collect();
        let leaves: Vec<&tch::Tensor> =
            wanted.iter().map(|(i, _)| tape.leaves[*i].as_ref().expect("tracked parent has a leaf")).collect();
        let root = (&tape.out * &grad.tensor).sum(tch::Kind::Float);
        let got = tch::Tensor::run_backward(&[root], &leaves, false, false);
        for ((_, id), g) in wanted.into_iter().zip(got) {
            grads.register::<LibTorch>(id, TchTensor::new(g));
        }
    }
}

fn alias(t: &TchTensor) -> TchTensor {
    TchTensor { tensor: t.tensor.shallow_clone(), storage: t.storage.clone() }
}

/// Autodiff path: one graph node with parents (x, h_0, θ).
fn run_autodiff(x: AdTensor, h0: AdTensor, theta: AdTensor, l: Layout) -> AdTensor {
    let tracked = [x.is_tracked(), h0.is_tracked(), theta.is_tracked()];
    let prep = TorchGruBackward.prepare::<burn_autodiff::checkpoint::strategy::NoCheckpointing>([
        x.node(),
        h0.node(),
        theta.node(),
    ]);
    let inputs = [Ad::inner(x), Ad::inner(h0), Ad::inner(theta)];
    match prep.compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let leaves: [Option<tch::Tensor>; 3] =
                std::array::from_fn(|i| tracked[i].then(|| inputs[i].tensor.detach().set_requires_grad(true)));
            let view =
                |i: usize| leaves[i].as_ref().map_or_else(|| inputs[i].tensor.shallow_clone(), |t| t.shallow_clone());
            let out = run(&view(0), &view(1), &view(2), l, true);
            let value = TchTensor::new(out.detach());
            let tape = Tape { leaves, out, _inputs: inputs.iter().map(alias).collect() };
            prep.finish(TapeState(Arc::new(Mutex::new(Some(tape)))), value)
        }
        OpsKind::UnTracked(prep) => {
            let _guard = tch::no_grad_guard();
            prep.finish(TchTensor::new(run(&inputs[0].tensor, &inputs[1].tensor, &inputs[2].tensor, l, false)))
        }
    }
}

/// The stacked GRU `grus` (layer-major, forward before backward direction) over x (B, T, d_in)
/// from h_0 (layers·dirs, B, H): (outputs of the last layer (B, T, dirs·H), h_n (layers·dirs, B,
/// H)). `None` when the tensors do not live on libtorch (the caller then loops op by op).
pub fn stacked_gru(
    grus: &[&Gru],
    bidirectional: bool,
    x: Tensor<3>,
    h0: Option<Tensor<3>>,
) -> Option<(Tensor<3>, Tensor<3>)> {
    let [b, t, d_in] = x.dims();
    let hidden = grus.first()?.d_hidden;
    let dirs = if bidirectional { 2 } else { 1 };
    let l = Layout { d_in, hidden, layers: grus.len() / dirs, bidirectional };
    let h0 = h0.unwrap_or_else(|| Tensor::zeros([l.layers * dirs, b, hidden], &x.device()));
    let theta = flatten(grus);
    let n_out = b * t * dirs * hidden;
    let flat: Tensor<1> = if let Ok(xa) = x.clone().try_into_primitive::<Ad>() {
        let h0 = h0.try_into_primitive::<Ad>().ok()?;
        let theta = theta.try_into_primitive::<Ad>().ok()?;
        Tensor::from_primitive::<Ad>(run_autodiff(xa, h0, theta, l))
    } else if let Ok(xp) = x.try_into_primitive::<LibTorch>() {
        let h0 = h0.try_into_primitive::<LibTorch>().ok()?;
        let theta = theta.try_into_primitive::<LibTorch>().ok()?;
        let _guard = tch::no_grad_guard();
        Tensor::from_primitive::<LibTorch>(TchTensor::new(run(&xp.tensor, &h0.tensor, &theta.tensor, l, false)))
    } else {
        return None;
    };
    let out = flat.clone().narrow(0, 0, n_out).reshape([b, t, dirs * hidden]);
    let hn = flat.narrow(0, n_out, l.layers * dirs * b * hidden).reshape([l.layers * dirs, b, hidden]);
    Some((out, hn))
}
