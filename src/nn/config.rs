//! Typed, validated TOML configuration of every network, loss and sampler (`configs/nn/*.toml`).
//!
//! [`NnConfig`] is self-contained so that the top-level `Config` can embed it as an `[nn]` table.
//! Unknown keys are rejected (`deny_unknown_fields`); [`NnConfig::validate`] checks ranges and
//! the shape arithmetic (conv stacks, decoder output size, U-Net horizon) and names the offending
//! key in its error. Where the paper and the released code differ, the code's behaviour is the
//! default and the paper's is a switch (see the `*_mode`/enum keys).

use serde::Deserialize;
use std::path::Path;

/// The paper/code numbers (128 px, N = 300, batch 32 × 16, …).
pub const PAPER_TOML: &str = include_str!("../../configs/nn/paper.toml");
/// A smaller CPU default (64 px, U-Net dim 64 mults 1-2-4, hidden 256, batch 8 × 16).
pub const CPU_TOML: &str = include_str!("../../configs/nn/cpu.toml");
/// The authors' reduced benchmark configuration (`dtamp bench nn`).
pub const REDUCED_TOML: &str = include_str!("../../configs/nn/reduced.toml");
/// The CPU sizes on state observations (the paper's D4RL-style variant).
pub const STATE_TOML: &str = include_str!("../../configs/nn/state.toml");
/// A tiny configuration for tests (runs in seconds).
pub const TINY_TOML: &str = include_str!("../../configs/nn/tiny.toml");

#[derive(Debug, thiserror::Error)]
pub enum NnConfigError {
    #[error("cannot read nn config file {file}: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("nn config {file}: {message}")]
    Parse { file: String, message: String },
    /// `key` is relative to the nn table (e.g. `unet.dim_mults`).
    #[error("nn config key `{key}` = {value}: {reason}")]
    Invalid { key: String, value: String, reason: String },
}

/// What the networks see of a state.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum ObsMode {
    /// The CALVIN variant: one static-camera RGB image, a perception CNN, an image decoder.
    Rgb,
    /// The paper's D4RL variant (reference §6): min–max-normalised robot_obs + scene_obs, identity
    /// perception, no decoder.
    State,
}

fn proprio_dim() -> usize {
    18
}

impl ObsMode {
    pub fn name(self) -> &'static str {
        match self {
            ObsMode::Rgb => "rgb",
            ObsMode::State => "state",
        }
    }
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct NnConfig {
    pub obs: ObsMode,
    /// Square RGB image side (rgb mode).
    pub image_size: usize,
    /// State features a network reads (state mode: 51, or 60 with the blocks' positions relative to
    /// the TCP; `data::features`).
    pub state_dim: usize,
    /// Width of the robot's proprioception (the 18 robot features), which `lmp.decoder_proprio`
    /// feeds the skill decoder.
    #[serde(default = "proprio_dim")]
    pub proprio_dim: usize,
    /// D: size of the milestone vector g = [g^a ; g^c]; each encoder half has d = D/2.
    pub goal_dim: usize,
    pub perception: PerceptionConfig,
    pub encoder: EncoderConfig,
    pub actor: ActorConfig,
    pub critic: CriticConfig,
    pub decoder: DecoderConfig,
    pub unet: UnetConfig,
    pub diffusion: DiffusionConfig,
    pub planner: PlannerConfig,
    pub dtamp: DtampConfig,
    pub lmp: LmpConfig,
}

/// Perception CNN (rgb mode): conv stack (ReLU), spatial softmax, MLP, L2 normalisation.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PerceptionConfig {
    /// Output channels of each conv layer (reference: 32, 64, 64).
    pub channels: Vec<usize>,
    /// Square kernel of each conv layer (reference: 8, 4, 3).
    pub kernels: Vec<usize>,
    /// Stride of each conv layer (reference: 4, 2, 1); no padding.
    pub strides: Vec<usize>,
    /// Hs: width of the two hidden layers after the spatial softmax (DTAMP 512; LMP uses `lmp.perception_hidden`).
    pub hidden: usize,
    /// Output embedding size (reference: 32 = D/2).
    pub out_dim: usize,
}

/// Goal encoders f_ω (one in the actor, one in the critic): MLP → L2 normalisation.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    pub hidden: Vec<usize>,
}

/// Actor π_ψ: MLP on [state embedding ; g^a_{k+1}], tanh output.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ActorConfig {
    pub hidden: Vec<usize>,
    pub layer_norm: bool,
    /// Output size: the LMP skill size (16) on CALVIN, or a raw action size.
    pub act_dim: usize,
}

/// Critic ensemble D_φ: heads on [state embedding ; action ; g^c], logits.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CriticConfig {
    pub hidden: Vec<usize>,
    pub layer_norm: bool,
    /// Number of heads (code: 4; the paper says 5).
    pub n_critics: usize,
}

/// Image decoder (rgb mode): Linear D → fc_dim, then transposed convs (no padding, ReLU, tanh last).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DecoderConfig {
    pub fc_dim: usize,
    /// Output channels of each transposed conv; the last must be 3.
    pub channels: Vec<usize>,
    pub kernels: Vec<usize>,
    pub strides: Vec<usize>,
}

/// Temporal U-Net ε_θ (decision-diffuser's TemporalUnet).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct UnetConfig {
    pub dim: usize,
    pub dim_mults: Vec<usize>,
    pub kernel: usize,
    /// GroupNorm groups (8).
    pub groups: usize,
    /// Condition ε_θ on Δ/Δ_max (needed for minimum-temporal-distance guidance; code: false).
    pub delta_condition: bool,
    /// Probability of dropping the Δ condition in training (classifier-free guidance; 0.1).
    pub condition_dropout: f64,
}

/// Latent diffusion (planner) training settings.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DiffusionConfig {
    /// H: latent points per plan, start and goal included (K = H − 2 milestones in between).
    pub horizon: usize,
    /// N: diffusion steps.
    pub steps: usize,
    /// s of the cosine schedule (0.008).
    pub cosine_s: f64,
    /// Δ_max: the largest interval between milestones in the data (normalises the Δ condition).
    pub delta_max: usize,
    /// s: the planner diffuses s·g (ours; the reference: 1). Each milestone half is a unit vector,
    /// so its entries are ≈ 1/√d; s = √d brings them to unit scale.
    #[serde(default = "one")]
    pub latent_scale: f64,
    /// What ε_θ's network outputs: "epsilon" (the reference, `predict_epsilon=True`), "x0" (the
    /// clean sequence, Diffuser's `predict_epsilon=False`) or "v" (ours). The loss is the squared
    /// error of that output; sampling converts an x̂_0 or v̂ output to ε̂, so every sampler works
    /// with all three.
    #[serde(default)]
    pub prediction: Prediction,
    /// Goal-padded sequences for the planner-only stage (ours; the reference: false). Each training
    /// sequence keeps k ~ U{1 … H−1} of its Δ-intervals and repeats its frame k in rows k … H−1, so
    /// the planner learns plans that reach a near goal in a few milestones and then hold it — the
    /// shape of an evaluation pair's recorded milestones — instead of always spanning (H−1)·Δ steps.
    #[serde(default)]
    pub goal_padding: bool,
    /// How ε_θ sees g_0 and g_goal: "inpaint" (the reference: rows 0 and H−1 only), "concat" (ours:
    /// also as input channels of every row) or "residual" (ours: "concat", and the diffusion runs on
    /// the deviation from the straight line g_0 → g_goal, so what stays put between start and goal
    /// is 0 to the network instead of a value to carry across the sequence).
    #[serde(default)]
    pub condition: PlanCondition,
    /// The plan's length as ε_θ's condition (ours; the reference: false; needs `goal_padding` and
    /// `unet.delta_condition`): the Δ input carries k/(H−1), the intervals until a sequence's goal
    /// row (H−1 when unpadded), instead of Δ/Δ_max, and a length head — an MLP on g_0 ‖ g_goal
    /// classifying k ∈ 1 … H−1, trained beside the diffusion loss in the planner-only stage —
    /// chooses k̂ when planning. An unconditioned planner must guess from g_0 and g_goal alone how
    /// many of its rows a pair needs, and averaging over that guess blurs every row.
    #[serde(default)]
    pub length_condition: bool,
    /// The residual's line at the plan's pace (ours; needs `length_condition` and `condition =
    /// "residual"`): ε_θ diffuses the deviation from a line that reaches g_goal at row k and holds
    /// it (training: each sequence's goal row; sampling: the head's k̂, the rows after it then g_goal
    /// exactly), instead of the line over all H rows, which a plan at the data's faster pace must
    /// undo in every row and which leaks into the plan wherever ε_θ is unsure (a block lifted by a
    /// ramp before the hand arrives).
    #[serde(default)]
    pub paced_line: bool,
    /// Weights of ranges of the planner's dimensions in its diffusion loss (ours; absent: every
    /// dimension 1, the reference): `[[first, end, weight], …]`, dimensions first ≤ d < end. A
    /// state-space planner's min–max scaled hand and hand-to-block offsets (the first 3 and the last
    /// 9 of the 60 state features) span the workspace, so the centimetres a grasp needs are a few
    /// hundredths of their range and count for little in an unweighted loss.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub loss_weights: Vec<(usize, usize, f64)>,
    /// What the planner diffuses: "code" (the reference: milestone codes g = [g^a ; g^c]) or
    /// "state" (ours, `obs = "state"` only: the min–max normalised states themselves, each planned
    /// row then encoded by the frozen goal encoders into the milestone the actor aims at). In state
    /// space what a skill changes (a block following the hand) is written in the same coordinates
    /// for every pair; `latent_scale` applies to codes only (normalised states are at unit scale).
    #[serde(default)]
    pub space: PlanSpace,
}

/// `diffusion.space`.
#[derive(Debug, Clone, Copy, Default, Deserialize, serde::Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum PlanSpace {
    #[default]
    Code,
    State,
}

/// `diffusion.condition`.
#[derive(Debug, Clone, Copy, Default, Deserialize, serde::Serialize, PartialEq, Eq, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum PlanCondition {
    #[default]
    Inpaint,
    Concat,
    Residual,
}

impl PlanCondition {
    /// Whether g_0 and g_goal are input channels of every row.
    pub fn concatenates(self) -> bool {
        self != PlanCondition::Inpaint
    }
}

/// The network's target in the diffusion loss (`diffusion.prediction`).
#[derive(Debug, Clone, Copy, Default, Deserialize, serde::Serialize, PartialEq, Eq, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum Prediction {
    /// ε (the reference).
    #[default]
    Epsilon,
    /// x_0 = the clean milestone sequence.
    X0,
    /// v = √ᾱ_n ε − √(1 − ᾱ_n) x_0 (Salimans & Ho 2022; ours): x̂_0 = √ᾱ_n x_n − √(1 − ᾱ_n) v̂ is
    /// ≈ x_n at low noise (what an x_0 network must rebuild through the U-Net's bottleneck) and
    /// ≈ −v̂ at high noise (where ε̂ errors blow up).
    V,
}

impl Prediction {
    /// The config spelling ("epsilon", "x0").
    pub fn name(self) -> &'static str {
        match self {
            Prediction::Epsilon => "epsilon",
            Prediction::X0 => "x0",
            Prediction::V => "v",
        }
    }
}

fn one() -> f64 {
    1.0
}

/// Which reverse process the planner runs.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum SamplerKind {
    /// The released code: DDPM posterior, N steps (default).
    Ddpm,
    /// Deterministic (η = 0) or stochastic DDIM on `ddim_steps` ≪ N evenly spaced steps (ours).
    Ddim,
    /// The paper's eq. (10): g^{n−1} ~ N(√ᾱ_{n−1} x̂_0, (1−ᾱ_{n−1}) I), N steps.
    PaperEq10,
}

/// Planner sampling settings (inference).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PlannerConfig {
    pub sampler: SamplerKind,
    /// Temperature on the initial and per-step noise (code: 0.5; 1.0 is the textbook sampler).
    pub noise_scale: f64,
    pub ddim_steps: usize,
    pub ddim_eta: f64,
    /// Clamp x̂_0 to ±clip_x0 in every step; 0 = off (code: off).
    pub clip_x0: f64,
    /// Minimum-temporal-distance guidance (paper eq. 13); needs `unet.delta_condition`.
    pub guidance: bool,
    /// β of eq. 13 (paper: 0.5).
    pub guidance_beta: f64,
    /// Δ_target / Δ_max (paper: 0.5).
    pub delta_target: f64,
    /// Plans sampled per (start, goal) pair (ours; the reference: 1). With more than one each pair
    /// keeps the best by `candidate_score` (`diffusion.space = "state"` only).
    #[serde(default = "one_candidate")]
    pub candidates: usize,
    /// How candidates are ranked: "critic" (the weakest interval's reachability logit) or
    /// "support" (the least supported row's distance to the nearest training state, negated).
    #[serde(default)]
    pub candidate_score: CandidateScore,
    /// A length-conditioned planner's k̂ (ours, `diffusion.length_condition`): absent = the length
    /// head's most probable k; q = the smallest k whose cumulative head probability reaches q (the
    /// head learns the play's pace, detours and idling included; a low q plans a pair at the pace of
    /// its shorter recorded paths).
    #[serde(default)]
    pub length_quantile: Option<f64>,
}

/// How a best-of-N planner ranks its candidate plans (`planner.candidate_score`).
#[derive(Debug, Clone, Copy, Deserialize, serde::Serialize, PartialEq, Eq, Default, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum CandidateScore {
    /// The critic's weakest interval ([`Dtamp::plan_feasibility`](crate::nn::dtamp::Dtamp::plan_feasibility)).
    #[default]
    Critic,
    /// The play data's support of the least supported row ([`plan_support`](crate::nn::dtamp::plan_support)).
    Support,
}

fn one_candidate() -> usize {
    1
}

/// Which negatives the critic's BCE uses.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum NegativeMode {
    /// CALVIN code: for each g^c_{i,k}, the nearest critic code of the other sequences (default).
    Nearest,
    /// D4RL code / paper's uniform s⁻: codes rolled by one sequence, time axis permuted.
    Shuffled,
}

/// DTAMP unified objective and optimiser.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DtampConfig {
    /// Sequences per batch (each of H frames).
    pub batch_size: usize,
    pub lr: f64,
    /// Learning rate of the planner's U-Net parameters when set (ours, not the reference: the code
    /// steps every parameter at `lr`). The same Adam, two parameter groups; the encoders still learn
    /// from the diffusion loss at `lr`. Absent = `lr`.
    #[serde(default)]
    pub planner_lr: Option<f64>,
    pub adam_eps: f64,
    /// Global gradient-norm clip; 0 = off (CALVIN code: off; D4RL code: 1.0).
    pub grad_clip: f64,
    /// λ̃ of the adaptive Q weight (0.05).
    pub rl_coeff: f64,
    /// α: weight of the diffusion loss (0.001).
    pub diffusion_coeff: f64,
    /// Weight of the reconstruction loss (50; ignored in state mode).
    pub decoder_coeff: f64,
    /// Updates during which the actor is trained by BC only (50 000).
    pub warmup_updates: usize,
    /// Ours: the BC-only warm-up as this share of the stage's updates (overrides `warmup_updates`;
    /// the reference's 50 000 of 1 000 000 is 0.05). Absent = `warmup_updates`, which at CPU budgets
    /// is longer than the whole stage, so the actor's Q term never trains.
    #[serde(default)]
    pub warmup_share: Option<f64>,
    /// Ours: every milestone interval Δ equals the skill length (`lmp.window`, the steps the agent
    /// runs a skill) instead of the reference's Δ ~ U{8 … 16}; skills are then labelled for that one
    /// window length only. Absent = false (the reference).
    #[serde(default)]
    pub skill_interval: bool,
    pub negatives: NegativeMode,
    /// Whether the goal-conditioned imitation losses (actor, critic) and the diffusion loss train
    /// the milestone encoders (true: the paper's DTAMP). False is the DTAMP−GCIL ablation: those
    /// losses see detached goal codes, so the encoders learn from the reconstruction loss only.
    #[serde(default = "yes")]
    pub gcil: bool,
}

fn yes() -> bool {
    true
}

impl DtampConfig {
    /// The BC-only warm-up of a stage of `steps` updates: `warmup_share` of them when set, else
    /// `warmup_updates`.
    pub fn warmup(&self, steps: usize) -> usize {
        self.warmup_share.map_or(self.warmup_updates, |s| (s * steps as f64).round() as usize)
    }
}

/// σ of the fixed-width Gaussian likelihood of `lmp.eef_loss = "mse"`: −log π = (μ̄ − a)² / 2σ².
pub const MSE_SIGMA: f64 = 0.1;

/// The skill decoder's end-effector loss (`lmp.eef_loss`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EefLoss {
    /// The reference: the discretised logistic mixture likelihood.
    #[default]
    Dml,
    /// Ours: the mixture mean regressed onto the action (Gaussian likelihood, σ = `MSE_SIGMA`).
    Mse,
}

/// Play-LMP skill model (reference §2.8).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LmpConfig {
    /// Robot action size (7: 6 end-effector dims + gripper).
    pub action_dim: usize,
    /// Skill latent size (16).
    pub skill_dim: usize,
    /// Frames per training window (16; windows shorter than this are padded by the sampler).
    pub window: usize,
    /// Hs of the LMP perceptions (256); conv stack and out_dim come from `[perception]`.
    pub perception_hidden: usize,
    pub recognition_hidden: usize,
    pub recognition_layers: usize,
    /// Proposal MLP width and number of hidden layers (256 × 3).
    pub proposal_hidden: usize,
    pub proposal_layers: usize,
    /// Goal encoder of the proposal network (256, 256).
    pub goal_encoder_hidden: Vec<usize>,
    pub decoder_hidden: usize,
    pub decoder_layers: usize,
    /// Ours, not the reference's (its networks never see robot_obs): the skill decoder also reads
    /// the min–max-normalised proprioception (robot_obs, 15-d: tcp position and orientation, gripper
    /// width, 7 joint angles, gripper command) of every frame, beside the image embedding and z.
    /// Only the decoder: milestones and goals stay image-only, as they must (a goal is an image).
    /// Off (the reference) when absent; ignored with `obs = "state"`, whose observations already
    /// hold robot_obs (see [`NnConfig::skill_decoder_proprio`]).
    #[serde(default)]
    pub decoder_proprio: bool,
    /// Ours: the decoder's likelihood counts only a window's real steps, not the padding after a
    /// window shorter than `window` (whose targets — zero motion — teach the skill to stop). Absent =
    /// false (the reference averages over the padded steps too).
    #[serde(default)]
    pub mask_padding: bool,
    /// The end-effector term of the decoder loss: `dml` (the reference: the discretised logistic
    /// mixture's likelihood) or `mse` (ours: the mixture mean regressed onto the recorded action,
    /// a Gaussian likelihood of fixed σ = [`MSE_SIGMA`]). Absent = `dml`.
    #[serde(default)]
    pub eef_loss: EefLoss,
    /// Logistic mixture components per end-effector dim (10).
    pub n_mixtures: usize,
    /// Bins of the discretised likelihood (code: 10, because of a positional argument; TACO-RL: 256).
    pub num_classes: usize,
    pub log_scale_min: f64,
    pub kl_coeff: f64,
    /// Weight of KL(q ‖ sg(p)); the rest goes to KL(sg(q) ‖ p) (0.2).
    pub kl_balance: f64,
    pub batch_size: usize,
    pub lr: f64,
    pub grad_clip: f64,
}

fn bad<T>(key: &str, value: impl std::fmt::Debug, reason: &str) -> Result<T, NnConfigError> {
    Err(NnConfigError::Invalid { key: key.into(), value: format!("{value:?}"), reason: reason.into() })
}

fn positive(key: &str, v: usize) -> Result<(), NnConfigError> {
    if v == 0 { bad(key, v, "must be positive") } else { Ok(()) }
}

fn positive_list(key: &str, v: &[usize]) -> Result<(), NnConfigError> {
    if v.contains(&0) { bad(key, v, "every entry must be positive") } else { Ok(()) }
}

fn finite_in(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), NnConfigError> {
    if v.is_finite() && (lo..=hi).contains(&v) { Ok(()) } else { bad(key, v, &format!("must be in [{lo}, {hi}]")) }
}

impl PerceptionConfig {
    /// Side of the last feature map for a `size`-pixel input, or an error naming the layer.
    pub fn feature_size(&self, size: usize) -> Result<usize, NnConfigError> {
        let mut s = size;
        for (i, (&k, &st)) in self.kernels.iter().zip(&self.strides).enumerate() {
            if s < k {
                return bad(
                    &format!("perception.kernels[{i}]"),
                    k,
                    &format!("larger than its {s}-pixel input (image_size {size})"),
                );
            }
            s = (s - k) / st + 1;
        }
        Ok(s)
    }
}

impl DecoderConfig {
    /// Output side of the transposed-conv stack: s ↦ (s − 1)·stride + kernel, from 1×1.
    pub fn output_size(&self) -> usize {
        self.kernels.iter().zip(&self.strides).fold(1, |s, (&k, &st)| (s - 1) * st + k)
    }
}

impl NnConfig {
    pub fn paper() -> NnConfig {
        NnConfig::from_toml_str(PAPER_TOML, "<embedded configs/nn/paper.toml>").expect("embedded paper.toml is valid")
    }

    pub fn cpu() -> NnConfig {
        NnConfig::from_toml_str(CPU_TOML, "<embedded configs/nn/cpu.toml>").expect("embedded cpu.toml is valid")
    }

    pub fn reduced() -> NnConfig {
        NnConfig::from_toml_str(REDUCED_TOML, "<embedded configs/nn/reduced.toml>")
            .expect("embedded reduced.toml is valid")
    }

    pub fn state() -> NnConfig {
        NnConfig::from_toml_str(STATE_TOML, "<embedded configs/nn/state.toml>").expect("embedded state.toml is valid")
    }

    pub fn tiny() -> NnConfig {
        NnConfig::from_toml_str(TINY_TOML, "<embedded configs/nn/tiny.toml>").expect("embedded tiny.toml is valid")
    }

    pub fn load(path: &Path) -> Result<NnConfig, NnConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| NnConfigError::Io { file: file.clone(), source })?;
        NnConfig::from_toml_str(&text, &file)
    }

    pub fn from_toml_str(text: &str, file: &str) -> Result<NnConfig, NnConfigError> {
        let cfg: NnConfig = toml::from_str(text)
            .map_err(|e| NnConfigError::Parse { file: file.to_string(), message: e.to_string() })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// d = D/2: the size of each encoder's half of a milestone.
    pub fn half_dim(&self) -> usize {
        self.goal_dim / 2
    }

    /// Width of a planner row: D (codes) or `state_dim` (`diffusion.space = "state"`).
    pub fn plan_dim(&self) -> usize {
        match self.diffusion.space {
            PlanSpace::Code => self.goal_dim,
            PlanSpace::State => self.state_dim,
        }
    }

    /// The planner's input scale: `diffusion.latent_scale` on codes, 1 on normalised states.
    pub fn plan_scale(&self) -> f64 {
        match self.diffusion.space {
            PlanSpace::Code => self.diffusion.latent_scale,
            PlanSpace::State => 1.0,
        }
    }

    /// Size of a perception embedding: the CNN's `out_dim` (rgb) or the raw state size (state).
    pub fn embed_dim(&self) -> usize {
        match self.obs {
            ObsMode::Rgb => self.perception.out_dim,
            ObsMode::State => self.state_dim,
        }
    }

    /// Whether the skill decoder reads robot_obs beside its perception (`lmp.decoder_proprio` in
    /// rgb mode; a state observation already is robot_obs ‖ scene_obs).
    pub fn skill_decoder_proprio(&self) -> bool {
        self.lmp.decoder_proprio && self.obs == ObsMode::Rgb
    }

    /// Checks ranges and shape arithmetic; the error names the key (relative to the nn table).
    pub fn validate(&self) -> Result<(), NnConfigError> {
        if self.goal_dim < 2 || !self.goal_dim.is_multiple_of(2) {
            return bad("goal_dim", self.goal_dim, "must be even and ≥ 2 (two encoder halves)");
        }
        match self.obs {
            ObsMode::Rgb => self.validate_rgb()?,
            ObsMode::State => positive("state_dim", self.state_dim)?,
        }
        positive_list("encoder.hidden", &self.encoder.hidden)?;
        positive_list("actor.hidden", &self.actor.hidden)?;
        positive("actor.act_dim", self.actor.act_dim)?;
        positive_list("critic.hidden", &self.critic.hidden)?;
        positive("critic.n_critics", self.critic.n_critics)?;
        self.validate_unet()?;
        self.validate_planner()?;
        self.validate_dtamp()?;
        self.validate_lmp()
    }

    fn validate_rgb(&self) -> Result<(), NnConfigError> {
        let p = &self.perception;
        if !(8..=1024).contains(&self.image_size) {
            return bad("image_size", self.image_size, "must be in 8..=1024 pixels");
        }
        if p.channels.is_empty() {
            return bad("perception.channels", &p.channels, "needs at least one conv layer");
        }
        if p.kernels.len() != p.channels.len() || p.strides.len() != p.channels.len() {
            return bad(
                "perception.kernels/strides",
                (&p.kernels, &p.strides),
                &format!("need one entry per conv layer ({})", p.channels.len()),
            );
        }
        positive_list("perception.channels", &p.channels)?;
        positive_list("perception.kernels", &p.kernels)?;
        positive_list("perception.strides", &p.strides)?;
        positive("perception.hidden", p.hidden)?;
        positive("perception.out_dim", p.out_dim)?;
        p.feature_size(self.image_size)?;
        let d = &self.decoder;
        if d.channels.is_empty() || d.kernels.len() != d.channels.len() || d.strides.len() != d.channels.len() {
            return bad(
                "decoder.channels/kernels/strides",
                (&d.channels, &d.kernels, &d.strides),
                "need equal, non-zero lengths",
            );
        }
        positive("decoder.fc_dim", d.fc_dim)?;
        positive_list("decoder.channels", &d.channels)?;
        positive_list("decoder.kernels", &d.kernels)?;
        positive_list("decoder.strides", &d.strides)?;
        if d.channels.last() != Some(&3) {
            return bad("decoder.channels", &d.channels, "the last layer must output 3 (RGB) channels");
        }
        if d.output_size() != self.image_size {
            return bad(
                "decoder.kernels/strides",
                (&d.kernels, &d.strides),
                &format!("produce {} px images but image_size is {}", d.output_size(), self.image_size),
            );
        }
        Ok(())
    }

    fn validate_unet(&self) -> Result<(), NnConfigError> {
        let u = &self.unet;
        positive("unet.dim", u.dim)?;
        positive("unet.groups", u.groups)?;
        if u.dim_mults.is_empty() {
            return bad("unet.dim_mults", &u.dim_mults, "needs at least one level");
        }
        positive_list("unet.dim_mults", &u.dim_mults)?;
        if u.kernel == 0 || u.kernel.is_multiple_of(2) {
            return bad("unet.kernel", u.kernel, "must be odd (same padding)");
        }
        for &m in &u.dim_mults {
            if !(u.dim * m).is_multiple_of(u.groups) {
                return bad(
                    "unet.dim_mults",
                    &u.dim_mults,
                    &format!("dim·mult = {} is not divisible by unet.groups", u.dim * m),
                );
            }
        }
        finite_in("unet.condition_dropout", u.condition_dropout, 0.0, 1.0)?;
        let d = &self.diffusion;
        let factor = 1usize << (u.dim_mults.len() - 1);
        if d.horizon < 3 || !d.horizon.is_multiple_of(factor) {
            return bad(
                "diffusion.horizon",
                d.horizon,
                &format!("must be ≥ 3 and divisible by 2^(levels−1) = {factor} (unet.dim_mults)"),
            );
        }
        if !(2..=10_000).contains(&d.steps) {
            return bad("diffusion.steps", d.steps, "must be in 2..=10000");
        }
        finite_in("diffusion.cosine_s", d.cosine_s, 0.0, 1.0)?;
        finite_in("diffusion.latent_scale", d.latent_scale, 1e-6, 1e6)?;
        positive("diffusion.delta_max", d.delta_max)
    }

    fn validate_planner(&self) -> Result<(), NnConfigError> {
        let p = &self.planner;
        finite_in("planner.noise_scale", p.noise_scale, 0.0, 10.0)?;
        if !(1..=self.diffusion.steps).contains(&p.ddim_steps) {
            return bad("planner.ddim_steps", p.ddim_steps, "must be in 1..=diffusion.steps");
        }
        finite_in("planner.ddim_eta", p.ddim_eta, 0.0, 1.0)?;
        finite_in("planner.clip_x0", p.clip_x0, 0.0, 1e6)?;
        finite_in("planner.guidance_beta", p.guidance_beta, 0.0, 100.0)?;
        finite_in("planner.delta_target", p.delta_target, 0.0, 1.0)?;
        if !(1..=64).contains(&p.candidates) {
            return bad("planner.candidates", p.candidates, "must be in 1..=64");
        }
        if p.candidates > 1 && self.diffusion.space != PlanSpace::State {
            return bad(
                "planner.candidates",
                p.candidates,
                "more than 1 needs diffusion.space = \"state\" (candidates are scored as planned states)",
            );
        }
        if p.guidance && !self.unet.delta_condition {
            return bad("planner.guidance", true, "needs unet.delta_condition = true (ε_θ must see Δ)");
        }
        let d = &self.diffusion;
        if d.length_condition && !(d.goal_padding && self.unet.delta_condition) {
            return bad(
                "diffusion.length_condition",
                true,
                "needs diffusion.goal_padding = true and unet.delta_condition = true (ε_θ sees the length as Δ)",
            );
        }
        if let Some(q) = p.length_quantile.filter(|q| !(q.is_finite() && *q > 0.0 && *q <= 1.0)) {
            return bad("planner.length_quantile", q, "must be in (0, 1]");
        }
        let dims = self.plan_dim();
        if let Some(&(a, b, w)) =
            d.loss_weights.iter().find(|&&(a, b, w)| !(a < b && b <= dims && w.is_finite() && w > 0.0))
        {
            return bad(
                "diffusion.loss_weights",
                (a, b, w),
                &format!(
                    "each [first, end, weight] needs first < end ≤ {dims} (the planner's dimensions) and weight > 0"
                ),
            );
        }
        if d.paced_line && !(d.length_condition && d.condition == PlanCondition::Residual) {
            return bad(
                "diffusion.paced_line",
                true,
                "needs diffusion.length_condition = true and diffusion.condition = \"residual\"",
            );
        }
        if d.length_condition && p.guidance {
            return bad("diffusion.length_condition", true, "cannot be combined with planner.guidance (both use Δ)");
        }
        if d.space == PlanSpace::State && self.obs != ObsMode::State {
            return bad("diffusion.space", "state", "needs obs = \"state\" (images have no state to plan in)");
        }
        Ok(())
    }

    fn validate_dtamp(&self) -> Result<(), NnConfigError> {
        let t = &self.dtamp;
        if t.batch_size < 2 {
            return bad("dtamp.batch_size", t.batch_size, "must be ≥ 2 (negatives come from other sequences)");
        }
        finite_in("dtamp.lr", t.lr, 1e-12, 1.0)?;
        if let Some(lr) = t.planner_lr {
            finite_in("dtamp.planner_lr", lr, 1e-12, 1.0)?;
        }
        finite_in("dtamp.adam_eps", t.adam_eps, 1e-20, 1.0)?;
        finite_in("dtamp.grad_clip", t.grad_clip, 0.0, 1e9)?;
        finite_in("dtamp.rl_coeff", t.rl_coeff, 0.0, 1e3)?;
        finite_in("dtamp.diffusion_coeff", t.diffusion_coeff, 0.0, 1e6)?;
        if let Some(s) = t.warmup_share {
            finite_in("dtamp.warmup_share", s, 0.0, 1.0)?;
        }
        finite_in("dtamp.decoder_coeff", t.decoder_coeff, 0.0, 1e6)
    }

    fn validate_lmp(&self) -> Result<(), NnConfigError> {
        let l = &self.lmp;
        if l.action_dim < 2 {
            return bad("lmp.action_dim", l.action_dim, "must be ≥ 2 (motion dims + gripper)");
        }
        for (key, v) in [
            ("lmp.skill_dim", l.skill_dim),
            ("lmp.perception_hidden", l.perception_hidden),
            ("lmp.recognition_hidden", l.recognition_hidden),
            ("lmp.recognition_layers", l.recognition_layers),
            ("lmp.proposal_hidden", l.proposal_hidden),
            ("lmp.decoder_hidden", l.decoder_hidden),
            ("lmp.decoder_layers", l.decoder_layers),
            ("lmp.n_mixtures", l.n_mixtures),
            ("lmp.batch_size", l.batch_size),
        ] {
            positive(key, v)?;
        }
        positive_list("lmp.goal_encoder_hidden", &l.goal_encoder_hidden)?;
        if l.window < 2 {
            return bad("lmp.window", l.window, "must be ≥ 2");
        }
        if l.num_classes < 2 {
            return bad("lmp.num_classes", l.num_classes, "must be ≥ 2 bins");
        }
        finite_in("lmp.log_scale_min", l.log_scale_min, -50.0, 0.0)?;
        finite_in("lmp.kl_coeff", l.kl_coeff, 0.0, 1e3)?;
        finite_in("lmp.kl_balance", l.kl_balance, 0.0, 1.0)?;
        finite_in("lmp.lr", l.lr, 1e-12, 1.0)?;
        finite_in("lmp.grad_clip", l.grad_clip, 0.0, 1e9)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_configs_are_valid() {
        assert_eq!(NnConfig::paper().image_size, 128);
        assert_eq!(NnConfig::cpu().image_size, 64);
        assert!(NnConfig::tiny().image_size <= 32);
        assert_eq!(NnConfig::state().obs, ObsMode::State);
    }

    #[test]
    fn reduced_is_cpu_at_the_authors_benchmark_sizes() {
        let (cpu, reduced) = (NnConfig::cpu(), NnConfig::reduced());
        assert_eq!((reduced.lmp.recognition_layers, reduced.unet.dim, reduced.unet.delta_condition), (4, 32, false));
        assert_eq!(reduced.diffusion.prediction, Prediction::Epsilon);
        let mut back = reduced.clone();
        back.lmp.recognition_layers = cpu.lmp.recognition_layers;
        back.unet.dim = cpu.unet.dim;
        back.unet.delta_condition = cpu.unet.delta_condition;
        back.diffusion.prediction = cpu.diffusion.prediction;
        assert_eq!(back, cpu, "otherwise reduced.toml equals cpu.toml");
    }

    #[test]
    fn unknown_key_is_named() {
        let text = CPU_TOML.replace("n_critics = 4", "n_critics = 4\nn_critix = 5");
        let err = NnConfig::from_toml_str(&text, "c.toml").unwrap_err().to_string();
        assert!(err.contains("n_critix") && err.contains("c.toml"), "{err}");
    }

    #[test]
    fn bad_values_name_their_key() {
        let cases = [
            (CPU_TOML, "dim_mults = [1, 2, 4]", "dim_mults = [1, 2, 4, 8, 8, 8]", "diffusion.horizon"),
            (CPU_TOML, "goal_dim = 64", "goal_dim = 63", "goal_dim"),
            (CPU_TOML, "kl_balance = 0.2", "kl_balance = 1.5", "lmp.kl_balance"),
            (PAPER_TOML, "guidance = false", "guidance = true", "planner.guidance"),
            (CPU_TOML, "image_size = 64 ", "image_size = 72 ", "decoder.kernels/strides"),
            (CPU_TOML, "kernels = [8, 4, 3]", "kernels = [70, 4, 3]", "perception.kernels[0]"),
            (
                STATE_TOML,
                "goal_padding = true",
                "goal_padding = false\nlength_condition = true",
                "diffusion.length_condition",
            ),
            (STATE_TOML, "goal_padding = true", "goal_padding = true\npaced_line = true", "diffusion.paced_line"),
            (
                STATE_TOML,
                "goal_padding = true",
                "goal_padding = true\nloss_weights = [[51, 61, 5.0]]",
                "diffusion.loss_weights",
            ),
        ];
        for (base, from, to, key) in cases {
            assert!(base.contains(from), "config lacks `{from}`");
            let err = NnConfig::from_toml_str(&base.replace(from, to), "c.toml").unwrap_err().to_string();
            assert!(err.contains(&format!("`{key}`")), "{to}: {err}");
        }
    }

    #[test]
    fn shape_arithmetic_matches_the_reference() {
        let p = NnConfig::paper();
        assert_eq!(p.perception.feature_size(128).unwrap(), 12);
        assert_eq!(p.decoder.output_size(), 128);
        let c = NnConfig::cpu();
        assert_eq!(c.decoder.output_size(), 64);
    }
}
