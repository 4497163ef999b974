//! Actor π_ψ(a | s, g^a) (reference §2.3): its own perception and goal encoder, and a head
//! concat[Perc_a(s), g^a] → [Linear → LayerNorm → ReLU] × 2 → Linear → tanh. On CALVIN the output
//! is an LMP skill z; in the state variant it can be a raw action.

use crate::nn::config::NnConfig;
use crate::nn::models::encoder::GoalEncoder;
use crate::nn::models::mlp::Mlp;
use crate::nn::models::perception::{Obs, Perception};
use burn::prelude::*;
use burn::tensor::activation::tanh;

#[derive(Module, Debug)]
pub struct Actor {
    pub perception: Perception,
    pub encoder: GoalEncoder,
    pub head: Mlp,
}

impl Actor {
    pub fn new(nn: &NnConfig, device: &Device) -> Actor {
        let perception = Perception::new(nn, nn.perception.hidden, device);
        let e = perception.out_dim();
        let d = nn.half_dim();
        Actor {
            encoder: GoalEncoder::new(e, &nn.encoder.hidden, d, device),
            head: Mlp::new(e + d, &nn.actor.hidden, nn.actor.act_dim, nn.actor.layer_norm, device),
            perception,
        }
    }

    /// (B, T, e) perception embeddings: Perc_a(s).
    pub fn embed(&self, obs: &Obs) -> Tensor<3> {
        self.perception.forward(obs)
    }

    /// g^a = Enc_a(Perc_a(s)) from embeddings.
    pub fn encode(&self, embedding: Tensor<3>) -> Tensor<3> {
        self.encoder.forward(embedding)
    }

    /// π(s, g^a) from the state embedding Perc_a(s) and the actor half of the target milestone.
    pub fn forward(&self, embedding: Tensor<3>, goal: Tensor<3>) -> Tensor<3> {
        tanh(self.head.forward(Tensor::cat(vec![embedding, goal], 2)))
    }
}
