//! Typed, validated TOML configuration. The CPU default (`configs/default.toml`) is embedded in
//! the binary; `--config FILE` replaces it. Unknown keys and out-of-range values are rejected
//! before any work starts, with an error naming the file, the key and the value.

use crate::nn::models::lmp::SkillAction;
pub use crate::sim::config::{RenderConfig, SimConfig};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The embedded CPU default configuration.
pub const DEFAULT_TOML: &str = include_str!("../configs/default.toml");

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {file}: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("config {file}: {message}")]
    Parse { file: String, message: String },
    #[error("config {file}: key `{key}` = {value}: {reason}")]
    Invalid { file: String, key: String, value: String, reason: String },
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub sim: SimConfig,
    pub render: RenderConfig,
    pub collect: CollectConfig,
    pub train: TrainConfig,
    /// Absent in configs written before evaluation existed: the embedded default is used.
    #[serde(default = "default_eval")]
    pub eval: EvalConfig,
}

fn default_eval() -> EvalConfig {
    Config::default_cpu().eval
}

/// Which agent `dtamp evaluate` runs.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum AgentKind {
    /// Plan once, follow the milestones (the paper's DTAMP).
    Dtamp,
    /// DTAMP + Replanning (paper Table 3): re-plan the rest whenever a milestone is reached.
    DtampReplan,
    /// DTAMP without the planner: the actor aims straight at the goal image (an ablation).
    DtampNoPlanner,
    /// A diagnostic of actor + skill decoder: the milestones are the pair's recorded frames every
    /// `skill_duration` steps (a perfect plan), followed like a planned one.
    DtampRecorded,
    /// A control for the planner: the H − 1 milestones lie on the straight line from g_0 to g_goal
    /// (each half renormalised), followed like a planned one. A planner worth its cost beats it.
    DtampStraight,
    /// Receding-horizon re-planning (ours): a fresh plan from g(s_t) to g_goal at every skill
    /// refresh, the actor aiming at its first milestone; the plan is never followed stale.
    DtampReceding,
    /// Re-executes the pair's recorded actions: a check of the harness itself, and the open-loop
    /// baseline of the robustness experiment (a plan replayed without feedback).
    Replay,
    /// Goal-conditioned behaviour cloning (a `gcbc` run): raw actions every step toward the goal.
    Gcbc,
    /// Play-LMP (a `play_lmp` run): a skill z ~ p(z | s, g) from the proposal prior every
    /// `skill_duration` steps (TACO-RL's protocol), decoded into actions.
    PlayLmp,
    /// A diagnostic of the skill decoder: the recognition network's skills of the pair's recorded
    /// windows, executed by the decoder in closed loop (any run with a Play-LMP model).
    SkillReplay,
    /// A trivial agent: uniformly random actions (the six end-effector dims in [−1, 1], the
    /// gripper ±1 with equal odds). Needs no trained run.
    Random,
    /// A trivial agent: no motion, the gripper command unchanged. Needs no trained run.
    Zero,
}

impl AgentKind {
    pub fn name(self) -> &'static str {
        match self {
            AgentKind::Dtamp => "dtamp",
            AgentKind::DtampReplan => "dtamp_replan",
            AgentKind::DtampNoPlanner => "dtamp_no_planner",
            AgentKind::DtampRecorded => "dtamp_recorded",
            AgentKind::DtampStraight => "dtamp_straight",
            AgentKind::DtampReceding => "dtamp_receding",
            AgentKind::Replay => "replay",
            AgentKind::Gcbc => "gcbc",
            AgentKind::PlayLmp => "play_lmp",
            AgentKind::SkillReplay => "skill_replay",
            AgentKind::Random => "random",
            AgentKind::Zero => "zero",
        }
    }

    pub const ALL: [AgentKind; 12] = [
        AgentKind::Dtamp,
        AgentKind::DtampReplan,
        AgentKind::DtampNoPlanner,
        AgentKind::DtampRecorded,
        AgentKind::DtampStraight,
        AgentKind::DtampReceding,
        AgentKind::Replay,
        AgentKind::Gcbc,
        AgentKind::PlayLmp,
        AgentKind::SkillReplay,
        AgentKind::Random,
        AgentKind::Zero,
    ];

    pub fn parse(s: &str) -> Result<AgentKind, String> {
        AgentKind::ALL.into_iter().find(|a| a.name() == s).ok_or_else(|| {
            let names: Vec<&str> = AgentKind::ALL.iter().map(|a| a.name()).collect();
            format!("unknown agent `{s}`; choose {}", names.join(", "))
        })
    }

    /// The agents that need no trained run: they are the trivial rows of every comparison.
    pub fn is_trivial(self) -> bool {
        matches!(self, AgentKind::Random | AgentKind::Zero | AgentKind::Replay)
    }
}

/// Which evaluation pairs a run is scored on (`eval.protocol`).
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq, Default, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum Protocol {
    /// One pair per (teleoperator skill window, n): pairs start where the work starts, every pair
    /// is its own event (the primary protocol; `data::index`).
    #[default]
    Windows,
    /// The released script's: pairs from every start frame, taken in `pair_order` (shortest first),
    /// `REFERENCE_ROLLOUTS` per number of tasks unless `rollouts` says otherwise.
    Reference,
}

impl Protocol {
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Windows => "windows",
            Protocol::Reference => "reference",
        }
    }
}

/// Rollouts per number of tasks of the reference protocol when `eval.rollouts` is absent (the
/// released script's 100).
pub const REFERENCE_ROLLOUTS: usize = 100;

/// What `calvin-train` trains (`train.method`, `--method`): DTAMP, its ablations, or a baseline.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq, Default, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum Method {
    /// Play-LMP pretraining → skill labels → DTAMP (the paper's CALVIN method).
    #[default]
    Dtamp,
    /// DTAMP−LMP: no skill model; the actor outputs the raw 7-d action of each milestone frame.
    DtampNoLmp,
    /// DTAMP−Recon: no decoder (reconstruction) loss.
    DtampNoRecon,
    /// DTAMP−GCIL: the milestone encoders learn from the reconstruction loss only (the goal codes
    /// are detached in the actor, critic and diffusion losses).
    DtampNoGcil,
    /// Goal-conditioned behaviour cloning: the same perception, raw actions, hindsight goals.
    Gcbc,
    /// Play-LMP alone (its proposal prior acts at evaluation).
    PlayLmp,
}

impl Method {
    pub const ALL: [Method; 6] =
        [Method::Dtamp, Method::DtampNoLmp, Method::DtampNoRecon, Method::DtampNoGcil, Method::Gcbc, Method::PlayLmp];

    pub fn name(self) -> &'static str {
        match self {
            Method::Dtamp => "dtamp",
            Method::DtampNoLmp => "dtamp_no_lmp",
            Method::DtampNoRecon => "dtamp_no_recon",
            Method::DtampNoGcil => "dtamp_no_gcil",
            Method::Gcbc => "gcbc",
            Method::PlayLmp => "play_lmp",
        }
    }

    pub fn parse(s: &str) -> Result<Method, String> {
        Method::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| {
            let names: Vec<&str> = Method::ALL.iter().map(|m| m.name()).collect();
            format!("unknown method `{s}`; choose {}", names.join(", "))
        })
    }

    /// Whether the method pretrains Play-LMP (and, for DTAMP, labels skills with it).
    pub fn uses_lmp(self) -> bool {
        matches!(self, Method::Dtamp | Method::DtampNoRecon | Method::DtampNoGcil | Method::PlayLmp)
    }

    /// Whether the method trains the DTAMP networks (every method but Play-LMP).
    pub fn trains_dtamp(self) -> bool {
        self != Method::PlayLmp
    }

    /// The networks a run of this method trains, from the configured ones: raw-action methods get
    /// a 7-d actor output, DTAMP−Recon no decoder loss, DTAMP−GCIL detached goal codes.
    pub fn networks(self, base: &crate::nn::config::NnConfig) -> crate::nn::config::NnConfig {
        let mut nn = base.clone();
        match self {
            Method::DtampNoLmp | Method::Gcbc => nn.actor.act_dim = nn.lmp.action_dim,
            Method::DtampNoRecon => nn.dtamp.decoder_coeff = 0.0,
            Method::DtampNoGcil => nn.dtamp.gcil = false,
            Method::Dtamp | Method::PlayLmp => {}
        }
        nn
    }

    /// The agent that evaluates a run of this method by default.
    pub fn default_agent(self, configured: AgentKind) -> AgentKind {
        match self {
            Method::Gcbc => AgentKind::Gcbc,
            Method::PlayLmp => AgentKind::PlayLmp,
            _ => configured,
        }
    }
}

/// When the agent moves on to the next milestone.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum MilestoneRule {
    /// The released code: every skill refresh, jump to the furthest milestone within δ and keep it
    /// as the target; drop the target after τ_lim steps; the goal is never tested.
    Code,
    /// The paper's Algorithm 1: after each step, move past the target once it is within δ or
    /// after τ_lim steps.
    Paper,
    /// Ours: the code's test at every skill refresh (the furthest milestone within δ, the goal
    /// excluded), but the agent moves past the reached milestone, as Algorithm 1 does; τ_lim as the
    /// code. A skill runs its full duration, and a reached milestone costs no more steps.
    Boundary,
}

/// What DTAMP + Replanning keeps of a fresh plan (`eval.replan_rows`).
#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, PartialEq, Eq, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum ReplanRows {
    /// As many milestones as were left, evenly spaced along the fresh plan (the milestone budget).
    #[default]
    Budget,
    /// Ours: the fresh plan's rows as planned — a goal-padded planner paces its own plans (one
    /// skill per row, then the goal held), and spacing them out would ask the actor to cover
    /// several skills' distance in one.
    Planned,
}

/// When DTAMP + Replanning re-plans (`eval.replan_on`).
#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, PartialEq, Eq, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum ReplanOn {
    /// Whenever a milestone is reached (the paper's DTAMP + Replanning).
    #[default]
    Reached,
    /// Ours: only when the target milestone times out (τ_lim) — a plan the actor keeps up with
    /// is kept, one it fell off is made again from where the arm is.
    Timeout,
}

/// Which reverse process plans the milestones at evaluation.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum EvalSampler {
    /// `planner.sampler` of the network configuration.
    Config,
    Ddpm,
    Ddim,
    PaperEq10,
}

/// Goal-chain evaluation (`[eval]`, `dtamp evaluate`).
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// The pairs scored: "windows" (default) or "reference".
    #[serde(default)]
    pub protocol: Protocol,
    /// Rollouts per number of tasks (fewer when the index holds fewer pairs); absent: every pair of
    /// the windows protocol, `REFERENCE_ROLLOUTS` of the reference protocol.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rollouts: Option<usize>,
    /// Numbers of tasks a goal image implies (each in 1..=3).
    pub tasks: Vec<usize>,
    /// Episode horizon (steps) for 1, 2 and 3 tasks.
    pub horizons: [usize; 3],
    pub agent: AgentKind,
    pub milestone_rule: MilestoneRule,
    /// δ: squared L2 distance in milestone space under which a milestone counts as reached.
    pub delta: f64,
    /// τ_lim: steps after which the agent gives up on a milestone.
    pub tau_lim: usize,
    /// Steps one skill z is executed before the actor is asked again.
    pub skill_duration: usize,
    /// How the Play-LMP skill decoder's action distribution becomes the executed action: "mean"
    /// (the reference: the mixture mean), "mode" (the most probable component's μ) or "sample".
    #[serde(default)]
    pub skill_action: SkillAction,
    pub sampler: EvalSampler,
    /// Pair order: "shortest" first (the reference) or "spread" evenly over the index.
    pub pair_order: PairOrder,
    /// Rollouts run in lockstep (their network calls are batched).
    pub batch: usize,
    /// Simulator worker threads.
    pub workers: usize,
    /// libtorch intra-op threads for the agent's network calls during rollouts (0 = libtorch's
    /// own choice, the machine's cores). One thread by default: a lockstep batch's calls are
    /// small, and on two threads OpenMP's wake-ups cost more than the second core gives.
    #[serde(default = "one_thread")]
    pub torch_threads: usize,
    /// Rollouts written as animated GIFs into eval/.
    pub gif_rollouts: usize,
    /// Ablations of the planner at evaluation; absent = the networks' `[planner]` values.
    /// DDIM reverse steps k (with `sampler = "ddim"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ddim_steps: Option<usize>,
    /// Minimum-temporal-distance guidance on or off (paper Table 4).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guidance: Option<bool>,
    /// Δ_target / Δ_max of the guidance (paper Table 4: 0.1 and 1.0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_target: Option<f64>,
    /// Ours: replace every planned milestone but the goal by the nearest code of a training frame
    /// (every `SNAP_STRIDE`-th), so the actor only ever aims at states the play data reached.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub snap_milestones: bool,
    /// What DTAMP + Replanning keeps of each fresh plan: "budget" (as many milestones as were left,
    /// evenly spaced) or "planned" (ours: the plan's rows as planned).
    #[serde(default)]
    pub replan_rows: ReplanRows,
    /// When DTAMP + Replanning re-plans: "reached" (a milestone reached, the paper) or "timeout"
    /// (ours: the target dropped after τ_lim; boundary and paper milestone rules).
    #[serde(default)]
    pub replan_on: ReplanOn,
    /// Plans sampled per pair, the best by `plan_score` kept (ours; absent: the networks'
    /// `planner.candidates`, 1 = the reference).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan_candidates: Option<usize>,
    /// How those candidates are ranked, "critic" or "support" (absent: `planner.candidate_score`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan_score: Option<crate::nn::config::CandidateScore>,
    /// A length-conditioned planner's k̂ quantile (absent: `planner.length_quantile`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub length_quantile: Option<f64>,
}

impl EvalConfig {
    /// The planner settings at evaluation: the network config's, with this section's ablations.
    pub fn planner(&self, base: &crate::nn::config::PlannerConfig) -> crate::nn::config::PlannerConfig {
        use crate::nn::config::SamplerKind;
        let mut p = base.clone();
        p.sampler = match self.sampler {
            EvalSampler::Config => p.sampler,
            EvalSampler::Ddpm => SamplerKind::Ddpm,
            EvalSampler::Ddim => SamplerKind::Ddim,
            EvalSampler::PaperEq10 => SamplerKind::PaperEq10,
        };
        if let Some(k) = self.ddim_steps {
            p.ddim_steps = k;
        }
        if let Some(g) = self.guidance {
            p.guidance = g;
        }
        if let Some(d) = self.delta_target {
            p.delta_target = d;
        }
        if let Some(n) = self.plan_candidates {
            p.candidates = n;
        }
        if let Some(score) = self.plan_score {
            p.candidate_score = score;
        }
        if let Some(q) = self.length_quantile {
            p.length_quantile = Some(q);
        }
        p
    }
}

fn one_thread() -> usize {
    1
}

#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum PairOrder {
    /// Every number of tasks shortest first (the reference's multi-task `lh_easy` order).
    Shortest,
    /// Evenly spread over the length-sorted index (harder pairs included).
    Spread,
    /// The reference's one-task protocol (`tacorl_easy`: shortest first *per task*): one-task pairs
    /// taken round-robin over the tasks, each task's shortest first; 2 and 3 tasks shortest first.
    PerTask,
}

impl PairOrder {
    pub fn name(self) -> &'static str {
        match self {
            PairOrder::Shortest => "shortest",
            PairOrder::Spread => "spread",
            PairOrder::PerTask => "per_task",
        }
    }
}

/// The training pipeline (`[train]`).
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Run name: the run is written to `<--out>/<run>/`.
    pub run: String,
    /// Dataset folder (collected with `[collect]` if it holds no finished dataset).
    pub dataset: String,
    /// Network configuration: "cpu", "paper", "state", "tiny" (embedded configs/nn/*.toml) or a TOML path.
    pub nn: String,
    /// Play-LMP pretraining updates.
    pub lmp_steps: usize,
    /// DTAMP unified-training updates (`--steps` overrides).
    pub dtamp_steps: usize,
    /// Planner-only updates after the DTAMP stage (ours; 0 = the reference, which trains the
    /// planner only jointly): the encoders are frozen, every training frame is encoded once into its
    /// milestone code, and ε_θ alone is trained on those codes (a fraction of a joint update's cost).
    #[serde(default)]
    pub planner_steps: usize,
    /// Sequences per planner-only update.
    #[serde(default = "planner_batch")]
    pub planner_batch: usize,
    /// Adam learning rate of the planner-only updates.
    #[serde(default = "planner_lr")]
    pub planner_lr: f64,
    /// How the planner-only stage's learning rate moves over its updates: "constant" (default) or
    /// "cosine" (ours: from `planner_lr` down to 0 at `planner_steps`, half a cosine period).
    #[serde(default)]
    pub planner_lr_schedule: LrSchedule,
    /// Updates between checkpoints (a crash loses at most this many).
    pub checkpoint_every: usize,
    /// Updates between log lines / metrics records.
    pub log_every: usize,
    pub keep_checkpoints: usize,
    /// Batches prepared ahead of the trainer.
    pub prefetch: usize,
    /// Windows per forward pass when labelling skills.
    pub label_batch: usize,
    /// libtorch intra-op threads while training (0 = libtorch's own choice, the machine's cores).
    /// The CPU default uses 1: on 2 cores the data-prefetch thread takes the other core, and the
    /// updates' many small ops run faster without OpenMP wake-ups (`bench nn --threads`).
    #[serde(default)]
    pub torch_threads: usize,
    /// libtorch threads for the planner-only stage (absent: `torch_threads`). Its sequences come
    /// from the codes in memory, so no prefetch thread needs the other core: on 2 cores its updates
    /// run 1.33× faster on 2 threads (`probe-planner`, docs/log.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub planner_threads: Option<usize>,
    /// Decay β of a moving average of the planner-only stage's U-Net weights, which the agent then
    /// plans with (ours, as Diffuser's trainer: 0.995; 0 = none, the DTAMP reference).
    #[serde(default)]
    pub planner_ema: f64,
    /// Evaluate the finished run with `[eval]` (a failure there is reported; the run is kept).
    #[serde(default = "yes")]
    pub evaluate: bool,
    /// What is trained: "dtamp" (default), "dtamp_no_lmp", "dtamp_no_recon", "dtamp_no_gcil",
    /// "gcbc" or "play_lmp" (`--method` overrides).
    #[serde(default)]
    pub method: Method,
}

fn yes() -> bool {
    true
}

fn planner_batch() -> usize {
    32
}

fn planner_lr() -> f64 {
    1e-3
}

/// A learning rate over a stage's updates (`train.planner_lr_schedule`).
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// The base rate at every update.
    #[default]
    Constant,
    /// `base · (1 + cos(π · step / steps)) / 2`: the base rate at the first update, 0 after the last.
    Cosine,
}

impl LrSchedule {
    /// The rate of update `step` (0-based) of `steps`.
    pub fn at(self, base: f64, step: usize, steps: usize) -> f64 {
        match self {
            LrSchedule::Constant => base,
            LrSchedule::Cosine => {
                let t = step as f64 / steps.max(1) as f64;
                base * 0.5 * (1.0 + (std::f64::consts::PI * t.min(1.0)).cos())
            }
        }
    }
}

/// Play-data collection (`[collect]`).
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CollectConfig {
    /// Frames collected by `dtamp collect` when `--frames` is not given.
    pub frames: usize,
    /// Frames per continuous episode (the last one may be shorter if the scene gets stuck).
    pub episode_frames: usize,
    /// Stored image sizes (rendered at `[render]` sizes, then area-resampled, like CALVIN's resize).
    pub static_size: u32,
    pub gripper_size: u32,
    /// gzip level of the HDF5 datasets (1 fast … 9 small).
    pub deflate: u8,
    /// Frames of validation play, collected as episodes of their own after the `frames` of
    /// training play (the evaluation pairs come from them).
    pub validation_frames: usize,
    /// Probability of an idle motion instead of a task between skills.
    pub idle_prob: f64,
    /// Longest evaluation pair (frames) for 1, 2 and 3 tasks.
    pub pair_max_len: [usize; 3],
    /// Window pairs whose hand starts closer than this (m) to where the first task acts are no
    /// test of that task and are left out of the index (`data::index`).
    pub pair_min_dist: f64,
    /// What `rel_actions` holds: "executed" (the commands sent, the operator's noise included),
    /// "clean" (the commands without that noise: DART-style corrective labels) or "measured"
    /// (CALVIN's construction from consecutive measured TCP poses). `exec_actions` always holds
    /// what was executed.
    #[serde(default)]
    pub action_label: ActionLabel,
    /// Worker threads when `--workers` is not given.
    pub workers: usize,
    /// Seed of the scripted play that `calvin-train` collects when its dataset is missing. Fixed,
    /// not the training `--seed`: every seed and method of a comparison must train and be scored on
    /// the same data and evaluation pairs.
    #[serde(default)]
    pub seed: u64,
}

/// What the recorded action label of a frame is (`collect.action_label`).
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum ActionLabel {
    /// The relative command sent to the controller (operator noise included).
    #[default]
    Executed,
    /// The operator's command without its noise (DART: perturbed execution, clean labels).
    Clean,
    /// `clip((tcp[t+1] − tcp[t]) / max_rel_pos)`, Euler differences wrapped / `max_rel_orn`
    /// (CALVIN's `rel_actions`), gripper as executed.
    Measured,
}

impl Config {
    /// The embedded CPU default.
    pub fn default_cpu() -> Config {
        Config::from_toml_str(DEFAULT_TOML, "<embedded configs/default.toml>")
            .expect("the embedded default config is valid")
    }

    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io { file: file.clone(), source })?;
        Config::from_toml_str(&text, &file)
    }

    /// The configuration as TOML (stored with every dataset and run).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("config serialises")
    }

    /// Loads `path` if given, else the embedded default.
    pub fn load_or_default(path: Option<&Path>) -> Result<Config, ConfigError> {
        match path {
            Some(p) => Config::load(p),
            None => Ok(Config::default_cpu()),
        }
    }

    pub fn from_toml_str(text: &str, file: &str) -> Result<Config, ConfigError> {
        let cfg: Config =
            toml::from_str(text).map_err(|e| ConfigError::Parse { file: file.to_string(), message: e.to_string() })?;
        cfg.validate(file)?;
        Ok(cfg)
    }

    /// Checks every section; `file` names where the values came from (a config file, or "the
    /// command line" after overrides were applied).
    pub fn validate(&self, file: &str) -> Result<(), ConfigError> {
        let bad = |key: &str, value: String, reason: &str| {
            Err(ConfigError::Invalid { file: file.into(), key: key.into(), value, reason: reason.into() })
        };
        let s = &self.sim;
        if !(1..=64).contains(&s.substeps) {
            return bad("sim.substeps", s.substeps.to_string(), "must be in 1..=64");
        }
        for (key, v) in [
            ("sim.max_rel_pos", s.max_rel_pos),
            ("sim.max_rel_orn", s.max_rel_orn),
            ("sim.max_joint_vel", s.max_joint_vel),
            ("sim.ik_damping", s.ik_damping),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(key, v.to_string(), "must be a positive finite number");
            }
        }
        if !(s.ik_null_gain.is_finite() && (0.0..=1.0).contains(&s.ik_null_gain)) {
            return bad("sim.ik_null_gain", s.ik_null_gain.to_string(), "must be in [0, 1]");
        }
        if !(1..=100).contains(&s.ik_iterations) {
            return bad("sim.ik_iterations", s.ik_iterations.to_string(), "must be in 1..=100");
        }
        for k in 0..3 {
            if !(s.workspace_min[k].is_finite() && s.workspace_max[k].is_finite())
                || s.workspace_min[k] >= s.workspace_max[k]
            {
                return bad(
                    "sim.workspace_min/workspace_max",
                    format!("{:?} / {:?}", s.workspace_min, s.workspace_max),
                    "need finite min < max on every axis",
                );
            }
        }
        if !(0.0..=1.0).contains(&s.random_action_prob) {
            return bad("sim.random_action_prob", s.random_action_prob.to_string(), "must be a probability in [0, 1]");
        }
        for (key, v) in
            [("render.static_size", self.render.static_size), ("render.gripper_size", self.render.gripper_size)]
        {
            if !(16..=1024).contains(&v) {
                return bad(key, v.to_string(), "must be in 16..=1024 pixels");
            }
        }
        let c = &self.collect;
        if c.episode_frames < 50 {
            return bad("collect.episode_frames", c.episode_frames.to_string(), "must be ≥ 50 frames");
        }
        if c.validation_frames == 0 {
            return bad("collect.validation_frames", "0".into(), "must be ≥ 1 (the evaluation pairs come from it)");
        }
        if !(c.idle_prob.is_finite() && (0.0..1.0).contains(&c.idle_prob)) {
            return bad("collect.idle_prob", c.idle_prob.to_string(), "must be a probability in [0, 1)");
        }
        if !(c.pair_min_dist.is_finite() && c.pair_min_dist >= 0.0) {
            return bad("collect.pair_min_dist", c.pair_min_dist.to_string(), "must be a distance ≥ 0 (m)");
        }
        if c.pair_max_len.iter().any(|&l| l <= crate::data::index::MIN_PAIR_LEN + 1) {
            return bad("collect.pair_max_len", format!("{:?}", c.pair_max_len), "each must exceed 11 frames");
        }
        for (key, v) in [("collect.static_size", c.static_size), ("collect.gripper_size", c.gripper_size)] {
            if !(16..=1024).contains(&v) {
                return bad(key, v.to_string(), "must be in 16..=1024 pixels");
            }
        }
        if !(1..=9).contains(&c.deflate) {
            return bad("collect.deflate", c.deflate.to_string(), "gzip level must be in 1..=9");
        }
        if !(1..=64).contains(&c.workers) {
            return bad("collect.workers", c.workers.to_string(), "must be in 1..=64");
        }
        let t = &self.train;
        for (key, v) in [("train.checkpoint_every", t.checkpoint_every), ("train.log_every", t.log_every)] {
            if v == 0 {
                return bad(key, "0".into(), "must be ≥ 1");
            }
        }
        if t.planner_batch == 0 {
            return bad("train.planner_batch", "0".into(), "must be ≥ 1");
        }
        if !(t.planner_lr.is_finite() && t.planner_lr > 0.0 && t.planner_lr <= 1.0) {
            return bad("train.planner_lr", t.planner_lr.to_string(), "must be in (0, 1]");
        }
        if !(t.planner_ema.is_finite() && (0.0..1.0).contains(&t.planner_ema)) {
            return bad("train.planner_ema", t.planner_ema.to_string(), "must be in [0, 1) (0 = no moving average)");
        }
        for (key, v) in [("train.torch_threads", Some(t.torch_threads)), ("train.planner_threads", t.planner_threads)] {
            if let Some(v) = v.filter(|&v| v > 256) {
                return bad(key, v.to_string(), "must be in 0..=256 (0 = every core)");
            }
        }
        let e = &self.eval;
        if let Some(q) = e.length_quantile.filter(|q| !(q.is_finite() && *q > 0.0 && *q <= 1.0)) {
            return bad("eval.length_quantile", q.to_string(), "must be in (0, 1]");
        }
        if let Some(n) = e.plan_candidates.filter(|n| !(1..=64).contains(n)) {
            return bad("eval.plan_candidates", n.to_string(), "must be in 1..=64");
        }
        if e.rollouts == Some(0) {
            return bad("eval.rollouts", "0".into(), "must be ≥ 1 (leave it out for every pair)");
        }
        if e.tasks.is_empty() || e.tasks.iter().any(|n| !(1..=3).contains(n)) {
            return bad("eval.tasks", format!("{:?}", e.tasks), "each number of tasks must be 1, 2 or 3");
        }
        if e.horizons.contains(&0) {
            return bad("eval.horizons", format!("{:?}", e.horizons), "must be ≥ 1 step each");
        }
        if !(e.delta.is_finite() && e.delta > 0.0) {
            return bad("eval.delta", e.delta.to_string(), "must be a positive finite number");
        }
        if e.ddim_steps == Some(0) {
            return bad("eval.ddim_steps", "0".into(), "must be ≥ 1");
        }
        if let Some(d) = e.delta_target.filter(|d| !(d.is_finite() && *d > 0.0 && *d <= 1.0)) {
            return bad("eval.delta_target", d.to_string(), "Δ_target / Δ_max must be in (0, 1]");
        }
        for (key, v) in
            [("eval.tau_lim", e.tau_lim), ("eval.skill_duration", e.skill_duration), ("eval.batch", e.batch)]
        {
            if v == 0 {
                return bad(key, "0".into(), "must be ≥ 1");
            }
        }
        if !(1..=64).contains(&e.workers) {
            return bad("eval.workers", e.workers.to_string(), "must be in 1..=64");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_is_valid() {
        let c = Config::default_cpu();
        assert_eq!(c.sim.substeps, 8);
        assert_eq!(c.render.static_size, 200);
    }

    #[test]
    fn shipped_configs_load_and_name_their_networks() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
        for (file, nn) in
            [("paper.toml", "paper"), ("state.toml", "state"), ("tiny.toml", "tiny"), ("default.toml", "cpu")]
        {
            let c = Config::load(&dir.join(file)).unwrap();
            assert_eq!(c.train.nn, nn, "{file}");
            if file != "tiny.toml" {
                assert_eq!(c.eval.horizons, [300, 300, 450], "{file}: the reference horizons");
            }
        }
        assert_eq!(Config::load(&dir.join("default.toml")).unwrap(), Config::default_cpu());
    }

    #[test]
    fn configs_without_an_eval_section_still_load() {
        let text = DEFAULT_TOML.split("\n[eval]").next().unwrap().replace("evaluate = true\n", "");
        let c = Config::from_toml_str(&text, "old.toml").unwrap();
        assert_eq!(c.eval, Config::default_cpu().eval);
        assert!(c.train.evaluate);
    }

    #[test]
    fn unknown_key_is_named() {
        let text = DEFAULT_TOML.replace("substeps = 8", "substeps = 8\nsubstepz = 3");
        let err = Config::from_toml_str(&text, "x.toml").unwrap_err().to_string();
        assert!(err.contains("x.toml") && err.contains("substepz"), "{err}");
    }

    #[test]
    fn unknown_skill_action_is_named() {
        let text = DEFAULT_TOML.replace("skill_action = \"mean\"", "skill_action = \"median\"");
        let err = Config::from_toml_str(&text, "z.toml").unwrap_err().to_string();
        assert!(err.contains("z.toml") && err.contains("median") && err.contains("skill_action"), "{err}");
        let text = DEFAULT_TOML.replace("skill_action = \"mean\"\n", "");
        assert_eq!(Config::from_toml_str(&text, "old.toml").unwrap().eval.skill_action, SkillAction::Mean);
    }

    #[test]
    fn evaluation_workers_are_capped() {
        let eval_section = DEFAULT_TOML.split("\n[eval]").nth(1).unwrap();
        let workers = eval_section.lines().find(|l| l.starts_with("workers = ")).unwrap();
        let text = DEFAULT_TOML.replace(
            &format!("[eval]{eval_section}"),
            &format!("[eval]{}", eval_section.replace(workers, "workers = 5000")),
        );
        let err = Config::from_toml_str(&text, "w.toml").unwrap_err().to_string();
        assert!(err.contains("eval.workers") && err.contains("5000") && err.contains("1..=64"), "{err}");
    }

    #[test]
    fn a_cosine_learning_rate_falls_from_the_base_to_zero_over_the_stage() {
        let (base, steps) = (1e-3, 100);
        assert_eq!(LrSchedule::Constant.at(base, 73, steps), base);
        let c = |step| LrSchedule::Cosine.at(base, step, steps);
        assert!((c(0) - base).abs() < 1e-12 && (c(50) - base / 2.0).abs() < 1e-12 && c(100).abs() < 1e-12);
        assert!((1..=100).all(|k| c(k) < c(k - 1)), "falls at every update");
        let text = DEFAULT_TOML.replace("planner_lr_schedule = \"constant\"", "planner_lr_schedule = \"cosine\"");
        assert_eq!(Config::from_toml_str(&text, "c.toml").unwrap().train.planner_lr_schedule, LrSchedule::Cosine);
        let text = DEFAULT_TOML.replace("planner_lr_schedule = \"constant\"", "planner_lr_schedule = \"linear\"");
        let err = Config::from_toml_str(&text, "c.toml").unwrap_err().to_string();
        assert!(err.contains("planner_lr_schedule"), "{err}");
    }

    #[test]
    fn bad_value_is_named() {
        let text = DEFAULT_TOML.replace("static_size = 200", "static_size = 3");
        let err = Config::from_toml_str(&text, "y.toml").unwrap_err().to_string();
        assert!(err.contains("render.static_size") && err.contains('3') && err.contains("y.toml"), "{err}");
    }
}
