//! Goal encoders f_ω (reference §2.2): an MLP on a perception embedding, L2-normalised, giving one
//! d = D/2 half of a milestone. The actor and the critic each own one (g^a and g^c); the milestone
//! is g_k = [g^a_k ; g^c_k]. The deterministic path is the one the code uses (`kl_coeff = 0`); the
//! unused stochastic variant is not ported.

use crate::nn::models::mlp::{Mlp, l2_normalize};
use burn::prelude::*;

#[derive(Module, Debug)]
pub struct GoalEncoder {
    mlp: Mlp,
}

impl GoalEncoder {
    pub fn new(d_in: usize, hidden: &[usize], d_out: usize, device: &Device) -> GoalEncoder {
        GoalEncoder { mlp: Mlp::new(d_in, hidden, d_out, false, device) }
    }

    /// (…, d_in) embeddings → (…, d) unit-norm codes.
    pub fn forward<const D: usize>(&self, embedding: Tensor<D>) -> Tensor<D> {
        l2_normalize(self.mlp.forward(embedding))
    }
}
