//! Play-LMP skill model (reference §2.8): pretrained, then frozen; DTAMP's actor outputs its
//! skill latents z ∈ (−1, 1)^skill_dim and its decoder turns (images, z) into robot actions.
//!
//! (Design notes: docs/design.md, "Module notes", `nn/models/lmp.rs`.)

use crate::nn::config::{EefLoss, LmpConfig, MSE_SIGMA, NnConfig};
use crate::nn::models::dml::Dml;
use crate::nn::models::encoder::GoalEncoder;
use crate::nn::models::gru::StackedGru;
use crate::nn::models::mlp::Mlp;
use crate::nn::models::perception::{Obs, Perception};
use crate::nn::rng::Noise;
use crate::nn::trainer::{LossValues, Trainer, finite_values};
use anyhow::{Result, bail};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::log_sigmoid;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// A diagonal Gaussian over pre-tanh skills; samples and the mean pass through tanh.
#[derive(Debug, Clone)]
pub struct SquashedGaussian {
    /// (B, skill_dim)
    pub mean: Tensor<2>,
    /// (B, skill_dim), clamped to [−20, 2]
    pub log_std: Tensor<2>,
}

impl SquashedGaussian {
    fn from_head(out: Tensor<2>, skill_dim: usize) -> Self {
        let mean = out.clone().narrow(1, 0, skill_dim);
        let log_std = out.narrow(1, skill_dim, skill_dim).clamp(-20.0, 2.0);
        SquashedGaussian { mean, log_std }
    }

    /// tanh(μ + σ ε), differentiable in μ and σ.
    pub fn rsample(&self, noise: &mut Noise) -> Tensor<2> {
        let eps = noise.gaussian(self.mean.dims(), &self.mean.device());
        (self.mean.clone() + self.log_std.clone().exp() * eps).tanh()
    }

    /// tanh(μ): the posterior mean used to label skills.
    pub fn squashed_mean(&self) -> Tensor<2> {
        self.mean.clone().tanh()
    }

    pub fn detach(&self) -> Self {
        SquashedGaussian { mean: self.mean.clone().detach(), log_std: self.log_std.clone().detach() }
    }

    /// Mean over batch and dims of KL(self ‖ other) between the pre-tanh Gaussians.
    pub fn kl(&self, other: &SquashedGaussian) -> Tensor<1> {
        let var_ratio = (self.log_std.clone() - other.log_std.clone()).mul_scalar(2.0).exp();
        let mean_term =
            (self.mean.clone() - other.mean.clone()).powi_scalar(2) / other.log_std.clone().mul_scalar(2.0).exp();
        (other.log_std.clone() - self.log_std.clone() + (var_ratio + mean_term).mul_scalar(0.5)).sub_scalar(0.5).mean()
    }
}

#[derive(Module, Debug)]
pub struct Recognition {
    pub perception: Perception,
    gru: StackedGru,
    head: Linear,
    skill_dim: usize,
}

impl Recognition {
    pub fn new(nn: &NnConfig, device: &Device) -> Self {
        let l = &nn.lmp;
        let perception = Perception::new(nn, l.perception_hidden, device);
        let d_in = perception.out_dim() + l.action_dim;
        Recognition {
            gru: StackedGru::new(d_in, l.recognition_hidden, l.recognition_layers, true, device),
            head: LinearConfig::new(2 * l.recognition_hidden, 2 * l.skill_dim).init(device),
            perception,
            skill_dim: l.skill_dim,
        }
    }

    /// q(z | o_{0:T−1}, a_{0:T−1}).
    pub fn forward(&self, obs: &Obs, actions: Tensor<3>) -> SquashedGaussian {
        self.forward_embedded(self.perception.forward(obs), actions)
    }

    /// q(z | ·) from per-frame perception embeddings (B, T, e) already computed by
    /// [`Recognition::perception`]: skill labelling embeds every frame once instead of once per
    /// window it belongs to.
    pub fn forward_embedded(&self, embedded: Tensor<3>, actions: Tensor<3>) -> SquashedGaussian {
        let [_, t, _] = embedded.dims();
        let x = Tensor::cat(vec![embedded, actions], 2);
        let (fwd, bwd) = self.gru.forward_bidirectional(x);
        let feature =
            Tensor::cat(vec![fwd.narrow(1, t - 1, 1).squeeze_dim::<2>(1), bwd.narrow(1, 0, 1).squeeze_dim::<2>(1)], 1);
        SquashedGaussian::from_head(self.head.forward(feature), self.skill_dim)
    }
}

#[derive(Module, Debug)]
pub struct Proposal {
    pub perception: Perception,
    goal_encoder: GoalEncoder,
    mlp: Mlp,
    skill_dim: usize,
}

impl Proposal {
    pub fn new(nn: &NnConfig, device: &Device) -> Self {
        let l = &nn.lmp;
        let perception = Perception::new(nn, l.perception_hidden, device);
        let e = perception.out_dim();
        Proposal {
            goal_encoder: GoalEncoder::new(e, &l.goal_encoder_hidden, e, device),
            mlp: Mlp::new(2 * e, &vec![l.proposal_hidden; l.proposal_layers], 2 * l.skill_dim, false, device),
            perception,
            skill_dim: l.skill_dim,
        }
    }

    /// p(z | s_0, s_goal) from single frames (B, 1, …).
    pub fn forward(&self, s0: &Obs, goal: &Obs) -> SquashedGaussian {
        let e0 = self.perception.forward(s0).squeeze_dim::<2>(1);
        let eg = self.goal_encoder.forward(self.perception.forward(goal).squeeze_dim::<2>(1));
        SquashedGaussian::from_head(self.mlp.forward(Tensor::cat(vec![e0, eg], 1)), self.skill_dim)
    }
}

/// The skill decoder's per-frame output: DML over the eef dims and the gripper logit.
#[derive(Debug, Clone)]
pub struct ActionDistribution {
    pub eef: Dml,
    /// (B, T, 1)
    pub gripper_logit: Tensor<3>,
}

/// How the skill decoder's action distribution becomes the executed action.
#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, PartialEq, Eq, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum SkillAction {
    /// The reference: Σ_j softmax(π)_j μ_j per end-effector dim (between the modes when unsure).
    #[default]
    Mean,
    /// μ of the most probable component per dim (ours: one of the data's modes, never a blend).
    Mode,
    /// A draw: component j ~ softmax(π), then a logistic sample around μ_j, clipped to [−1, 1].
    Sample,
}

impl SkillAction {
    pub fn name(self) -> &'static str {
        match self {
            SkillAction::Mean => "mean",
            SkillAction::Mode => "mode",
            SkillAction::Sample => "sample",
        }
    }
}

impl ActionDistribution {
    /// (B, T, A) deterministic actions: the mixture mean for the eef dims, ±1 for the gripper.
    pub fn deterministic(&self) -> Tensor<3> {
        Tensor::cat(vec![self.eef.mean(), self.gripper()], 2)
    }

    /// (B, T, A) actions by `rule` for the eef dims (`log_scale_min` clamps a sample's log-scale),
    /// the gripper ±1 by the sign of its logit.
    pub fn action(&self, rule: SkillAction, log_scale_min: f64, noise: &mut Noise) -> Tensor<3> {
        let eef = match rule {
            SkillAction::Mean => self.eef.mean(),
            SkillAction::Mode => self.eef.mode(),
            SkillAction::Sample => self.eef.sample(log_scale_min, noise),
        };
        Tensor::cat(vec![eef, self.gripper()], 2)
    }

    fn gripper(&self) -> Tensor<3> {
        self.gripper_logit.clone().greater_elem(0.0).float().mul_scalar(2.0).sub_scalar(1.0)
    }
}

/// The recurrent state of the skill decoder between control steps (one (B, hidden) per layer).
#[derive(Debug, Clone)]
pub struct DecoderState {
    pub hidden: Vec<Tensor<2>>,
}

#[derive(Module, Debug)]
pub struct SkillDecoder {
    pub perception: Perception,
    gru: StackedGru,
    means: Linear,
    log_scales: Linear,
    logits: Linear,
    gripper: Linear,
    eef_dims: usize,
    n_mixtures: usize,
    /// Width of the proprioception input (`lmp.decoder_proprio`: `proprio_dim`, else 0).
    proprio_dim: usize,
}

impl SkillDecoder {
    pub fn new(nn: &NnConfig, device: &Device) -> Self {
        let l = &nn.lmp;
        let perception = Perception::new(nn, l.perception_hidden, device);
        let h = l.decoder_hidden;
        let eef = l.action_dim - 1;
        let head = || LinearConfig::new(h, eef * l.n_mixtures).init(device);
        let proprio_dim = if nn.skill_decoder_proprio() { nn.proprio_dim } else { 0 };
        SkillDecoder {
            gru: StackedGru::new(perception.out_dim() + l.skill_dim + proprio_dim, h, l.decoder_layers, false, device),
            means: head(),
            log_scales: head(),
            logits: head(),
            gripper: LinearConfig::new(h, 1).init(device),
            perception,
            eef_dims: eef,
            n_mixtures: l.n_mixtures,
            proprio_dim,
        }
    }

    /// Whether the decoder reads proprioception (`lmp.decoder_proprio`).
    pub fn uses_proprio(&self) -> bool {
        self.proprio_dim > 0
    }

    /// Width of the proprioception input (0 without it).
    pub fn proprio_dim(&self) -> usize {
        self.proprio_dim
    }

    /// π(a_t | o_{≤t}, z) for every t of (B, T, …) frames, continuing from `state` (fresh if None).
    /// `proprio` is (B, T, proprio_dim) normalised robot_obs, required iff
    /// [`uses_proprio`](Self::uses_proprio) (ignored otherwise).
    pub fn forward(
        &self,
        obs: &Obs,
        proprio: Option<&Tensor<3>>,
        z: Tensor<2>,
        state: Option<&DecoderState>,
    ) -> (ActionDistribution, DecoderState) {
        let [b, t] = obs.batch_time();
        let zs = z.unsqueeze_dim::<3>(1).repeat_dim(1, t);
        let mut parts = vec![self.perception.forward(obs), zs];
        if self.uses_proprio() {
            let p = proprio.expect("a skill decoder with lmp.decoder_proprio needs robot_obs");
            assert_eq!(p.dims(), [b, t, self.proprio_dim], "skill decoder proprioception shape");
            parts.push(p.clone());
        }
        let x = Tensor::cat(parts, 2);
        let (h, finals) = self.gru.forward(x, state.map(|s| s.hidden.as_slice()));
        let shape = [b, t, self.eef_dims, self.n_mixtures];
        let eef = Dml {
            means: self.means.forward(h.clone()).reshape(shape),
            log_scales: self.log_scales.forward(h.clone()).reshape(shape),
            logits: self.logits.forward(h.clone()).reshape(shape),
        };
        (ActionDistribution { eef, gripper_logit: self.gripper.forward(h) }, DecoderState { hidden: finals })
    }

    /// One control step: the deterministic action (B, A) for the newest frame (B, 1, …), given the
    /// state after the frames seen since the skill started (None at a skill's first frame). Equal to
    /// running [`forward`](Self::forward) over the whole history and taking its last output.
    pub fn step(
        &self,
        frame: &Obs,
        proprio: Option<&Tensor<3>>,
        z: Tensor<2>,
        state: Option<&DecoderState>,
    ) -> (Tensor<2>, DecoderState) {
        let (dist, state) = self.forward(frame, proprio, z, state);
        (dist.deterministic().squeeze_dim::<2>(1), state)
    }
}

/// One LMP training batch: windows of T frames and actions, and the frame after each window.
#[derive(Debug, Clone)]
pub struct LmpBatch {
    /// (B, T, …)
    pub obs: Obs,
    /// (B, T, action_dim), gripper (last dim) ±1.
    pub actions: Tensor<3>,
    /// (B, 1, …) goal frame o_{t+ℓ}.
    pub goal: Obs,
    /// (B, T, proprio_dim) normalised robot_obs of the window's frames (`lmp.decoder_proprio`).
    pub proprio: Option<Tensor<3>>,
    /// (B, T): 1 on a window's real steps, 0 on its padding (`lmp.mask_padding`); `None` = every
    /// step counts (the reference).
    pub mask: Option<Tensor<2>>,
}

#[derive(Debug, Clone)]
pub struct LmpLosses {
    pub total: Tensor<1>,
    /// −mean log π(a | o, z)
    pub nll: Tensor<1>,
    /// KL_bal (unweighted)
    pub kl: Tensor<1>,
}

#[derive(Module, Debug)]
pub struct Lmp {
    pub recognition: Recognition,
    pub proposal: Proposal,
    pub decoder: SkillDecoder,
    #[module(skip)]
    cfg: LmpConfig,
}

impl Lmp {
    pub fn new(nn: &NnConfig, device: &Device) -> Lmp {
        Lmp {
            recognition: Recognition::new(nn, device),
            proposal: Proposal::new(nn, device),
            decoder: SkillDecoder::new(nn, device),
            cfg: nn.lmp.clone(),
        }
    }

    pub fn config(&self) -> &LmpConfig {
        &self.cfg
    }

    /// tanh(μ_q): the recognition posterior mean, used to label DTAMP's skills.
    pub fn skill_mean(&self, obs: &Obs, actions: Tensor<3>) -> Tensor<2> {
        self.recognition.forward(obs, actions).squashed_mean()
    }

    /// (B, T) log π(a_t | o_≤t, z): mean over eef dims of the DML log-likelihood (or, with
    /// `lmp.eef_loss = "mse"`, of the Gaussian one around the mixture mean, up to a constant) plus
    /// the gripper's Bernoulli log-likelihood (target 1 iff a_grip == 1).
    pub fn action_log_prob(&self, dist: &ActionDistribution, actions: Tensor<3>) -> Tensor<2> {
        let eef = self.cfg.action_dim - 1;
        let y = actions.clone().narrow(2, 0, eef);
        let grip = actions.narrow(2, eef, 1).equal_elem(1.0).float();
        let lp_eef = match self.cfg.eef_loss {
            EefLoss::Dml => dist.eef.log_prob(y, self.cfg.num_classes, self.cfg.log_scale_min).mean_dim(2),
            EefLoss::Mse => (dist.eef.mean() - y).powi_scalar(2).mean_dim(2).div_scalar(-2.0 * MSE_SIGMA * MSE_SIGMA),
        };
        let l = dist.gripper_logit.clone();
        let lp_grip = grip.clone() * log_sigmoid(l.clone()) + (grip.neg().add_scalar(1.0)) * log_sigmoid(l.neg());
        (lp_eef + lp_grip).squeeze_dim(2)
    }

    pub fn loss(&self, batch: &LmpBatch, rng: &mut impl Rng) -> Result<LmpLosses> {
        let [b, t] = batch.obs.batch_time();
        let [ba, ta, a] = batch.actions.dims();
        if (ba, ta, a) != (b, t, self.cfg.action_dim) {
            bail!(
                "LMP batch: actions are {:?}, expected [{b}, {t}, {}] (lmp.action_dim)",
                [ba, ta, a],
                self.cfg.action_dim
            );
        }
        let pd = self.decoder.proprio_dim();
        if self.decoder.uses_proprio() && batch.proprio.as_ref().is_none_or(|p| p.dims() != [b, t, pd]) {
            bail!(
                "LMP batch: lmp.decoder_proprio needs robot_obs of shape [{b}, {t}, {pd}], got {:?}",
                batch.proprio.as_ref().map(|p| p.dims())
            );
        }
        let q = self.recognition.forward(&batch.obs, batch.actions.clone());
        let p = self.proposal.forward(&batch.obs.narrow_time(0, 1), &batch.goal);
        let z = q.rsample(&mut Noise::Shared(rng));
        let (dist, _) = self.decoder.forward(&batch.obs, batch.proprio.as_ref(), z, None);
        let nll = step_nll(self.action_log_prob(&dist, batch.actions.clone()), batch.mask.as_ref());
        let rho = self.cfg.kl_balance;
        let kl = q.kl(&p.detach()).mul_scalar(rho) + q.detach().kl(&p).mul_scalar(1.0 - rho);
        let total = nll.clone() + kl.clone().mul_scalar(self.cfg.kl_coeff);
        Ok(LmpLosses { total, nll, kl })
    }
}

/// −mean of the (B, T) step log-likelihoods `lp`, over the steps where `mask` is 1 (all without one).
pub fn step_nll(lp: Tensor<2>, mask: Option<&Tensor<2>>) -> Tensor<1> {
    match mask {
        Some(m) => (lp * m.clone()).sum().div(m.clone().sum().clamp_min(1.0)).neg(),
        None => lp.mean().neg(),
    }
}

/// The LMP trainer: Adam with `lmp.lr`, global gradient-norm clip `lmp.grad_clip` (1.0).
pub fn lmp_trainer(model: Lmp, adam_eps: f64) -> Trainer<Lmp> {
    let (lr, clip) = (model.cfg.lr, model.cfg.grad_clip);
    Trainer::new(model, lr, adam_eps, clip)
}

impl Trainer<Lmp> {
    /// One LMP update; errors (before touching the weights) if a loss is not finite.
    pub fn step(&mut self, batch: &LmpBatch, rng: &mut impl Rng) -> Result<LossValues> {
        let l = self.model.loss(batch, rng)?;
        let values = finite_values(&[("nll", l.nll), ("kl", l.kl), ("total", l.total.clone())])?;
        self.apply(l.total);
        Ok(values)
    }
}
