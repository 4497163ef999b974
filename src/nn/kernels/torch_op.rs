//! A libtorch computation run as **one** Burn operation; under autodiff, one graph node whose
//! backward pass is libtorch's own autograd through that computation.
//!
//! Why: through Burn's dispatch and autodiff layers every tensor op costs tens of µs forward and
//! more backward, and our small networks are op-overhead bound on the CPU. Where libtorch has a
//! fused kernel for a chain of ops (`at::gru` for a whole GRU stack, `group_norm` and `mish` for
//! the U-Net's Conv1d → GroupNorm → Mish block), calling it directly turns a dozen Burn nodes
//! into one.
//!
//! (Design notes: docs/design.md, "Module notes", `nn/kernels/torch_op.rs`.)

#![allow(deprecated)] // burn-tch is marked deprecated upstream; it is our backend (see nn::device).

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

/// One input of [`call`]: a Burn tensor of any rank, unwrapped to its backend primitive.
pub enum Input {
    Autodiff(AdTensor),
    Plain(TchTensor),
}

impl Input {
    /// `None` when `t` lives on neither `Autodiff<LibTorch>` nor `LibTorch`.
    pub fn new<const D: usize>(t: Tensor<D>) -> Option<Input> {
        if t.is_autodiff() {
            t.try_into_primitive::<Ad>().ok().map(Input::Autodiff)
        } else {
            t.try_into_primitive::<LibTorch>().ok().map(Input::Plain)
        }
    }
}

/// The recorded libtorch tape of one forward call: the leaves standing for the tracked inputs
/// and the output they produced.
struct Tape<const N: usize> {
    leaves: [Option<tch::Tensor>; N],
    out: tch::Tensor,
    /// Burn's handles of the inputs and of the output value, held so that Burn never reuses
    /// their buffers in place while the tape still reads them (libtorch saves e.g. a tanh's or
    /// a relu's output for its backward pass; Burn writes in place only into unshared buffers).
    _shared: Vec<TchTensor>,
}

/// A graph node's state, taken once by its backward pass (Burn wants node states `Clone + Debug`).
struct Once<S>(Arc<Mutex<Option<S>>>);

impl<S> Once<S> {
    fn new(state: S) -> Self {
        Once(Arc::new(Mutex::new(Some(state))))
    }

    fn take(&self) -> S {
        self.0.lock().expect("node state lock").take().expect("a node's backward pass runs once")
    }
}

impl<S> Clone for Once<S> {
    fn clone(&self) -> Self {
        Once(self.0.clone())
    }
}

impl<S> std::fmt::Debug for Once<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Once")
    }
}

#[derive(Debug)]
struct TorchBackward;

impl<const N: usize> Backward<LibTorch, N> for TorchBackward {
    type State = Once<Tape<N>>;

    fn backward(self, ops: Ops<Self::State, N>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<LibTorch>(&ops.node);
        let tape = ops.state.take();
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

/// The backward pass of a [`call_manual`] op: the output's gradient in, each input's gradient out
/// (`None` where it is not needed).
pub type ManualBackward<const N: usize> = Box<dyn FnOnce(&tch::Tensor) -> [Option<tch::Tensor>; N] + Send>;

/// A [`ManualBackward`] and Burn's handles of the buffers it may read (held shared, so that Burn
/// does not reuse them in place before the backward pass ran).
type ManualTape<const N: usize> = (ManualBackward<N>, Vec<TchTensor>);

#[derive(Debug)]
struct ManualOp;

impl<const N: usize> Backward<LibTorch, N> for ManualOp {
    type State = Once<ManualTape<N>>;

    fn backward(self, ops: Ops<Self::State, N>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<LibTorch>(&ops.node);
        let (backward, _shared) = ops.state.take();
        let got = {
            let _guard = tch::no_grad_guard();
            backward(&grad.tensor)
        };
        for (parent, g) in ops.parents.iter().zip(got) {
            if let (Some(p), Some(g)) = (parent, g) {
                grads.register::<LibTorch>(p.id, TchTensor::new(g));
            }
        }
    }
}

/// `f` as one Burn op whose backward pass is written by hand: `f` gets the libtorch tensors and
/// whether gradients are wanted (`false` for inference), runs under `no_grad`, and returns the
/// output and, when they are wanted, the closure computing the inputs' gradients from the
/// output's (it owns whatever it saved). `None` as [`call`].
pub fn call_manual<const N: usize, const D: usize>(
    inputs: [Option<Input>; N],
    f: impl FnOnce(&[tch::Tensor; N], bool) -> (tch::Tensor, Option<ManualBackward<N>>),
) -> Option<Tensor<D>> {
    if !inputs.iter().all(|i| matches!(i, Some(Input::Autodiff(_)))) {
        return call_untracked(inputs.into(), |t| f(t.try_into().expect("N inputs"), false).0);
    }
    let prims = inputs.map(|i| match i {
        Some(Input::Autodiff(p)) => p,
        _ => unreachable!("checked above"),
    });
    let prep = ManualOp
        .prepare::<burn_autodiff::checkpoint::strategy::NoCheckpointing>(std::array::from_fn(|i| prims[i].node()));
    let inner: [TchTensor; N] = prims.map(Ad::inner);
    let _guard = tch::no_grad_guard();
    let views: [tch::Tensor; N] = std::array::from_fn(|i| inner[i].tensor.shallow_clone());
    let out = match prep.compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let (out, backward) = f(&views, true);
            let value = TchTensor::new(out);
            let backward = backward.expect("a tracked manual op returns its backward pass");
            // The inputs' and the output's buffers stay shared while the backward pass may read them.
            let shared = inner.iter().chain([&value]).map(alias).collect();
            prep.finish(Once::new((backward, shared)), value)
        }
        OpsKind::UnTracked(prep) => prep.finish(TchTensor::new(f(&views, false).0)),
    };
    Some(Tensor::from_primitive::<Ad>(out))
}

fn alias(t: &TchTensor) -> TchTensor {
    TchTensor { tensor: t.tensor.shallow_clone(), storage: t.storage.clone() }
}

fn run_autodiff<const N: usize>(inputs: [AdTensor; N], f: impl Fn(&[tch::Tensor; N], bool) -> tch::Tensor) -> AdTensor {
    let tracked: [bool; N] = std::array::from_fn(|i| inputs[i].is_tracked());
    let prep = TorchBackward
        .prepare::<burn_autodiff::checkpoint::strategy::NoCheckpointing>(std::array::from_fn(|i| inputs[i].node()));
    let inner: [TchTensor; N] = inputs.map(Ad::inner);
    match prep.compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let leaves: [Option<tch::Tensor>; N] =
                std::array::from_fn(|i| tracked[i].then(|| inner[i].tensor.detach().set_requires_grad(true)));
            let views: [tch::Tensor; N] = std::array::from_fn(|i| {
                leaves[i].as_ref().map_or_else(|| inner[i].tensor.shallow_clone(), |t| t.shallow_clone())
            });
            let out = f(&views, true);
            let value = TchTensor::new(out.detach());
            let tape = Tape { leaves, out, _shared: inner.iter().chain([&value]).map(alias).collect() };
            prep.finish(Once::new(tape), value)
        }
        OpsKind::UnTracked(prep) => {
            let _guard = tch::no_grad_guard();
            let views: [tch::Tensor; N] = std::array::from_fn(|i| inner[i].tensor.shallow_clone());
            prep.finish(TchTensor::new(f(&views, false)))
        }
    }
}

/// `f` (libtorch tensors in, one libtorch tensor of rank `D` out; its `bool` says whether
/// gradients are being recorded, i.e. training) as one Burn op on `inputs`. `None` when an input
/// is missing or not on libtorch, or the inputs mix autodiff and plain tensors (the caller then
/// runs Burn ops).
pub fn call<const N: usize, const D: usize>(
    inputs: [Option<Input>; N],
    f: impl Fn(&[tch::Tensor; N], bool) -> tch::Tensor,
) -> Option<Tensor<D>> {
    if inputs.iter().all(|i| matches!(i, Some(Input::Autodiff(_)))) {
        let prims = inputs.map(|i| match i {
            Some(Input::Autodiff(p)) => p,
            _ => unreachable!("checked above"),
        });
        Some(Tensor::from_primitive::<Ad>(run_autodiff(prims, f)))
    } else {
        call_untracked(inputs.into(), |t| f(t.try_into().expect("N inputs"), false))
    }
}

/// `f` on plain (non-autodiff) libtorch tensors under `no_grad`, any number of them: inference.
/// `None` when an input is missing, tracked by autodiff or not on libtorch.
pub fn call_untracked<const D: usize>(
    inputs: Vec<Option<Input>>,
    f: impl FnOnce(&[tch::Tensor]) -> tch::Tensor,
) -> Option<Tensor<D>> {
    let tensors = inputs
        .into_iter()
        .map(|i| match i {
            Some(Input::Plain(p)) => Some(p.tensor),
            _ => None,
        })
        .collect::<Option<Vec<_>>>()?;
    let _guard = tch::no_grad_guard();
    Some(Tensor::from_primitive::<LibTorch>(TchTensor::new(f(&tensors))))
}
