//! Critic ensemble D_φ(s, a, g^c) (reference §2.4): a shared perception and goal encoder and
//! `n_critics` independent heads concat[Perc_c(s), a, g^c] → [Linear → LayerNorm → ReLU] × 2 →
//! Linear 1. Heads output logits log(D / (1 − D)), the paper's log p(g | s, a) up to a constant;
//! the actor uses the minimum over heads. No target networks.

use crate::nn::config::NnConfig;
use crate::nn::models::encoder::GoalEncoder;
use crate::nn::models::mlp::Mlp;
use crate::nn::models::perception::{Obs, Perception};
use burn::prelude::*;

#[derive(Module, Debug)]
pub struct Critic {
    pub perception: Perception,
    pub encoder: GoalEncoder,
    pub heads: Vec<Mlp>,
}

impl Critic {
    pub fn new(nn: &NnConfig, device: &Device) -> Critic {
        let perception = Perception::new(nn, nn.perception.hidden, device);
        let e = perception.out_dim();
        let d = nn.half_dim();
        let d_in = e + nn.actor.act_dim + d;
        Critic {
            encoder: GoalEncoder::new(e, &nn.encoder.hidden, d, device),
            heads: (0..nn.critic.n_critics)
                .map(|_| Mlp::new(d_in, &nn.critic.hidden, 1, nn.critic.layer_norm, device))
                .collect(),
            perception,
        }
    }

    /// (B, T, e) perception embeddings: Perc_c(s).
    pub fn embed(&self, obs: &Obs) -> Tensor<3> {
        self.perception.forward(obs)
    }

    /// g^c = Enc_c(Perc_c(s)) from embeddings.
    pub fn encode(&self, embedding: Tensor<3>) -> Tensor<3> {
        self.encoder.forward(embedding)
    }

    /// (B, T, n_critics) logits of D(s, a, g^c).
    pub fn forward(&self, embedding: Tensor<3>, action: Tensor<3>, goal: Tensor<3>) -> Tensor<3> {
        let x = Tensor::cat(vec![embedding, action, goal], 2);
        Tensor::cat(self.heads.iter().map(|h| h.forward(x.clone())).collect(), 2)
    }

    /// (B, T) minimum over heads.
    pub fn min_q(&self, embedding: Tensor<3>, action: Tensor<3>, goal: Tensor<3>) -> Tensor<2> {
        self.forward(embedding, action, goal).min_dim(2).squeeze_dim(2)
    }
}
