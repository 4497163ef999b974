//! One Adam over all parameters of a module ([`FusedAdam`]: PyTorch defaults β = (0.9, 0.999), no weight decay,
//! ε from the config), with optional global gradient-norm clipping and a finiteness check that
//! names the offending loss term before any weight is touched.

use crate::nn::grads::{clip_global_norm, take_grads};
use crate::nn::kernels::adam::FusedAdam;
use anyhow::{Result, bail};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use std::path::Path;

pub struct Trainer<M: Module> {
    pub model: M,
    optim: ModuleOptimizer,
    lr: f64,
    grad_clip: f64,
    /// Updates taken so far.
    pub updates: usize,
}

impl<M: Module> Trainer<M> {
    /// `grad_clip` = 0 disables clipping.
    pub fn new(model: M, lr: f64, adam_eps: f64, grad_clip: f64) -> Self {
        let optim = ModuleOptimizer::from(FusedAdam::new(adam_eps as f32));
        Trainer { model, optim, lr, grad_clip, updates: 0 }
    }

    /// Burn's own Adam in place of [`FusedAdam`] (the same update up to float rounding; `bench nn`
    /// times both).
    pub fn with_burn_adam(mut self, adam_eps: f64) -> Self {
        self.optim = AdamConfig::new().with_epsilon(adam_eps as f32).init();
        self
    }

    /// The learning rate of the next updates (a schedule sets it before each).
    pub fn set_lr(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// Backpropagates `loss`, clips, and takes one Adam step. Returns the gradient norm when
    /// clipping is on (else 0).
    pub fn apply(&mut self, loss: Tensor<1>) -> f64 {
        self.apply_groups(loss, |m| m, None)
    }

    /// Like [`apply`](Self::apply), with the parameters of the sub-module `part(model)` stepped at
    /// learning rate `part_lr` when it is given (the same Adam; clipping uses the norm over all
    /// gradients).
    pub fn apply_groups<S: Module>(&mut self, loss: Tensor<1>, part: fn(&M) -> &S, part_lr: Option<f64>) -> f64 {
        let grads = loss.backward();
        let mut grads = GradientsParams::from_grads(grads, &self.model);
        let norm = if self.grad_clip > 0.0 { clip_global_norm(&self.model, &mut grads, self.grad_clip) } else { 0.0 };
        let part = part_lr.map(|lr| (take_grads(part(&self.model), &mut grads), lr));
        self.model = self.optim.step(self.lr, self.model.clone(), grads);
        if let Some((grads, lr)) = part {
            self.model = self.optim.step(lr, self.model.clone(), grads);
        }
        self.updates += 1;
        norm
    }

    /// Saves the optimiser state (the model is saved with `Module::save_file`).
    pub fn save_optimizer(&self, path: &Path) -> Result<()> {
        self.optim.save(path).map_err(|e| anyhow::anyhow!("saving optimizer to {}: {e}", path.display()))
    }

    pub fn load_optimizer(mut self, path: &Path) -> Result<Self> {
        self.optim =
            self.optim.load(path).map_err(|e| anyhow::anyhow!("loading optimizer from {}: {e}", path.display()))?;
        Ok(self)
    }
}

/// Reads named scalar losses to the host, failing with the first non-finite one's name.
pub fn finite_values(terms: &[(&'static str, Tensor<1>)]) -> Result<LossValues> {
    let mut out = Vec::with_capacity(terms.len());
    for (name, t) in terms {
        let v = t.clone().into_scalar::<f32>() as f64;
        if !v.is_finite() {
            bail!("loss term `{name}` is {v} (not finite); update skipped");
        }
        out.push((*name, v));
    }
    Ok(LossValues(out))
}

/// Named loss values of one update.
#[derive(Debug, Clone, PartialEq)]
pub struct LossValues(pub Vec<(&'static str, f64)>);

impl LossValues {
    pub fn get(&self, name: &str) -> Option<f64> {
        self.0.iter().find(|(n, _)| *n == name).map(|(_, v)| *v)
    }
}

impl std::fmt::Display for LossValues {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, (n, v)) in self.0.iter().enumerate() {
            write!(f, "{}{n} {v:.5}", if i > 0 { ", " } else { "" })?;
        }
        Ok(())
    }
}
