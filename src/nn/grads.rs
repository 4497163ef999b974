//! Gradient bookkeeping: squared norms per module (used to check gradient routing) and global
//! norm clipping of a whole module's gradients (PyTorch's `clip_grad_norm_`), and stop-gradient
//! copies of modules.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::Gradients;

struct SqNorm<'a> {
    grads: &'a Gradients,
    total: Option<Tensor<1>>,
}

impl ModuleVisitor for SqNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = param.val().grad(self.grads) {
            let s = g.powi_scalar(2).sum();
            self.total = Some(match self.total.take() {
                Some(t) => t + s,
                None => s,
            });
        }
    }
}

/// Σ ‖∂L/∂θ‖² over the parameters of `module` that the backward pass reached (0 if none).
pub fn grad_sq_norm<M: Module>(module: &M, grads: &Gradients) -> f64 {
    let mut v = SqNorm { grads, total: None };
    module.visit(&mut v);
    v.total.map_or(0.0, |t| t.into_scalar::<f32>() as f64)
}

struct ParamSqNorm<'a> {
    grads: &'a GradientsParams,
    total: Option<Tensor<1>>,
}

impl ModuleVisitor for ParamSqNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            let s = g.powi_scalar(2).sum();
            self.total = Some(match self.total.take() {
                Some(t) => t + s,
                None => s,
            });
        }
    }
}

struct Scale<'a> {
    grads: &'a mut GradientsParams,
    factor: f64,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register(param.id, g.mul_scalar(self.factor));
        }
    }
}

/// Scales all gradients by min(1, max_norm / ‖g‖) where ‖g‖ is the global L2 norm; returns ‖g‖.
pub fn clip_global_norm<M: Module>(module: &M, grads: &mut GradientsParams, max_norm: f64) -> f64 {
    let mut v = ParamSqNorm { grads, total: None };
    module.visit(&mut v);
    let norm = v.total.map_or(0.0, |t| t.into_scalar::<f32>() as f64).sqrt();
    if norm > max_norm {
        module.visit(&mut Scale { grads, factor: max_norm / (norm + 1e-6) });
    }
    norm
}

struct Take<'a> {
    from: &'a mut GradientsParams,
    into: GradientsParams,
}

impl ModuleVisitor for Take<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.from.remove::<D>(param.id) {
            self.into.register(param.id, g);
        }
    }
}

/// Moves the gradients of `part`'s parameters out of `grads` (a whole model's) into their own set.
pub fn take_grads<M: Module>(part: &M, grads: &mut GradientsParams) -> GradientsParams {
    let mut v = Take { from: grads, into: GradientsParams::new() };
    part.visit(&mut v);
    v.into
}

struct Detach;

impl ModuleMapper for Detach {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.map(|t| t.detach())
    }
}

/// A copy of `module` whose parameters are detached: gradients flow through its inputs but never
/// reach the original parameters (the code's per-step deepcopy of the critic).
pub fn stop_gradient<M: Module>(module: &M) -> M {
    module.clone().map(&mut Detach)
}
