//! Discretised mixture of logistics (DML) over actions in [−1, 1] (reference §2.8), the
//! end-effector head of the Play-LMP skill decoder.
//!
//! Per dimension y: K_mix logistic components (μ_j, log s_j ≥ `log_scale_min`, mixture logits π_j)
//! and `num_classes` bins of half-width 1/(num_classes − 1):
//! - y < −0.999: log σ((y − μ + w)/s); y > 0.999: log(1 − σ((y − μ − w)/s));
//! - else log max(Δcdf, 1e-12) if Δcdf > 1e-5, otherwise the mid-point density fallback
//!   log pdf(y) − log((num_classes − 1)/2);
//! - then log Σ_j softmax(π)_j p_j (a logsumexp).
//!   Evaluated at the bin centres the probabilities tile the real line and sum to 1.

use crate::nn::rng::Noise;
use burn::prelude::*;
use burn::tensor::activation::{log_softmax, sigmoid, softmax, softplus};

/// Mixture parameters, each (B, T, A, K_mix).
#[derive(Debug, Clone)]
pub struct Dml {
    pub means: Tensor<4>,
    pub log_scales: Tensor<4>,
    pub logits: Tensor<4>,
}

impl Dml {
    /// (B, T, A) log-likelihood of y (B, T, A).
    pub fn log_prob(&self, y: Tensor<3>, num_classes: usize, log_scale_min: f64) -> Tensor<3> {
        let y = y.unsqueeze_dim::<4>(3);
        let half_width = 1.0 / (num_classes as f64 - 1.0);
        let log_s = self.log_scales.clone().clamp_min(log_scale_min);
        let inv_s = log_s.clone().neg().exp();
        let centered = y.clone() - self.means.clone();
        let plus_in = (centered.clone().add_scalar(half_width)) * inv_s.clone();
        let min_in = (centered.clone().sub_scalar(half_width)) * inv_s.clone();
        let mid_in = centered * inv_s;
        // log σ(x) = x − softplus(x); log(1 − σ(x)) = −softplus(x).
        let log_cdf_plus = plus_in.clone() - softplus(plus_in.clone(), 1.0);
        let log_one_minus_cdf_min = softplus(min_in.clone(), 1.0).neg();
        let cdf_delta = sigmoid(plus_in) - sigmoid(min_in);
        let log_pdf_mid = mid_in.clone() - log_s - softplus(mid_in, 1.0).mul_scalar(2.0);
        let interior = cdf_delta.clone().clamp_min(1e-12).log().mask_where(
            cdf_delta.lower_equal_elem(1e-5),
            log_pdf_mid.sub_scalar(((num_classes as f64 - 1.0) / 2.0).ln()),
        );
        let log_probs = interior
            .mask_where(y.clone().greater_elem(0.999), log_one_minus_cdf_min)
            .mask_where(y.lower_elem(-0.999), log_cdf_plus);
        logsumexp_last(log_probs + log_softmax(self.logits.clone(), 3))
    }

    /// (B, T, A) deterministic action Σ_j softmax(π)_j μ_j (not clamped, as in the code).
    pub fn mean(&self) -> Tensor<3> {
        (softmax(self.logits.clone(), 3) * self.means.clone()).sum_dim(3).squeeze_dim(3)
    }

    /// (B, T, A) μ_j of the component with the largest mixture logit π_j (not clamped).
    pub fn mode(&self) -> Tensor<3> {
        self.means.clone().gather(3, self.logits.clone().argmax(3)).squeeze_dim(3)
    }

    /// (B, T, A) one draw from the mixture: j by Gumbel-max over π, then μ_j + s_j·logit(u) with
    /// u ~ U(0, 1) and log s_j clamped at `log_scale_min` (as in the likelihood), clipped to [−1, 1].
    pub fn sample(&self, log_scale_min: f64, noise: &mut Noise) -> Tensor<3> {
        let dims = self.logits.dims();
        // U(ε, 1 − ε) with ε = 1e-6, so logs stay finite.
        let u = noise.uniform([dims[0], dims[1], dims[2], dims[3] + 1], 1e-6, 1.0 - 1e-6, &self.logits.device());
        let gumbel = u.clone().narrow(3, 0, dims[3]).log().neg().log().neg();
        let j = (self.logits.clone() + gumbel).argmax(3);
        let mu = self.means.clone().gather(3, j.clone());
        let s = self.log_scales.clone().gather(3, j).clamp_min(log_scale_min).exp();
        let v = u.narrow(3, dims[3], 1);
        let logit = v.clone().log() - v.neg().add_scalar(1.0).log();
        (mu + s * logit).clamp(-1.0, 1.0).squeeze_dim(3)
    }
}

/// log Σ exp over the last dimension of a rank-4 tensor, stabilised by the (detached) maximum.
fn logsumexp_last(x: Tensor<4>) -> Tensor<3> {
    let m = x.clone().max_dim(3).detach();
    ((x - m.clone()).exp().sum_dim(3).log() + m).squeeze_dim(3)
}
