//! `dtamp evaluate`: goal-image chains that imply 1, 2 and 3 tasks, from the validation index of
//! the run's dataset (or another's: held-out evaluation), scored by the task oracle, under the
//! windows or the reference protocol; reports in `runs/<run>/eval/`. The trivial agents (random,
//! zero, replay) need no run.
//! `dtamp dump-milestones`: decoded milestone strips and rollout GIFs.

pub mod compare;
pub mod dump;
pub mod journal;
pub mod report;
pub mod rollout;
pub mod skill_probe;

use crate::config::{
    AgentKind, Config, EvalConfig, EvalSampler, Method, MilestoneRule, PairOrder, Protocol, REFERENCE_ROLLOUTS,
    ReplanRows,
};
use crate::data::store::{Dataset, Pair};
use crate::nn::config::{PlannerConfig, SamplerKind};
use crate::nn::models::lmp::SkillAction;
use crate::sim::tasks::TaskSet;
use anyhow::{Context, Result, bail};
use burn::prelude::Device;
use report::Report;
use rollout::{RolloutRecord, RolloutSpec, run_rollouts, run_some_rollouts};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What `dtamp evaluate` is asked: the run, the pairs and the overrides of `[eval]` (the command
/// line's argument struct: its flags are these fields).
#[derive(Debug, Clone, clap::Args)]
pub struct EvalOpts {
    /// The training run (default: runs/default); its config names the dataset. The trivial agents
    /// (random, zero, replay) need none: then the dataset's own configuration is used.
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Report folder (default: `<run>/eval`, or `<run>/eval-<agent>…` for other agents and
    /// variants; without a run `runs/baselines/<dataset>/<agent>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Dataset folder (default: the run's `train.dataset`).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Held-out evaluation: score the run on this dataset's validation pairs (e.g. another play
    /// seed); a dataset of another scene, controller or image size is refused.
    #[arg(long, value_name = "DATASET", conflicts_with = "dataset")]
    pub pairs_from: Option<PathBuf>,
    /// The evaluation pairs (default: eval.protocol).
    #[arg(long, value_enum)]
    pub protocol: Option<Protocol>,
    /// Rollouts per number of tasks (default: eval.rollouts, absent = every window pair).
    #[arg(long)]
    pub rollouts: Option<usize>,
    /// Numbers of tasks, e.g. 1,2,3 (default: eval.tasks).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Option<Vec<usize>>,
    /// The agent (default: eval.agent; runs of the gcbc and play_lmp methods use their own).
    #[arg(long, value_enum)]
    pub agent: Option<AgentKind>,
    /// Simulator worker threads (default: eval.workers).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Only pairs whose target tasks include this one (e.g. open_drawer).
    #[arg(long)]
    pub only_task: Option<String>,
    /// Pair order of the reference protocol (default: eval.pair_order).
    #[arg(long, value_enum)]
    pub pair_order: Option<PairOrder>,
    #[command(flatten)]
    pub planner: PlannerOverrides,
    /// Also write each rollout's initial plan to `plans.jsonl` in the report folder: the planner's
    /// sampled rows, row 0 the start (the normalised states of a state-space planner, else codes).
    #[arg(long)]
    pub record_plans: bool,
    /// Robustness: probability of a random action per step (default: the run's
    /// sim.random_action_prob).
    #[arg(long)]
    pub random_action_prob: Option<f64>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Set by the caller (the command line parses `--device`).
    #[arg(skip = crate::nn::device::DeviceSpec::Cpu.device())]
    pub device: Device,
    #[arg(skip)]
    pub show_progress: bool,
}

impl EvalOpts {
    /// The run's own `[eval]` settings, nothing overridden, on `device` (no progress bars).
    pub fn new(run: PathBuf, seed: u64, device: Device) -> EvalOpts {
        EvalOpts {
            run: Some(run),
            out: None,
            dataset: None,
            pairs_from: None,
            protocol: None,
            rollouts: None,
            tasks: None,
            agent: None,
            workers: None,
            only_task: None,
            pair_order: None,
            planner: PlannerOverrides::default(),
            record_plans: false,
            random_action_prob: None,
            seed,
            device,
            show_progress: false,
        }
    }
}

/// Overrides of the planner and milestone-following settings at evaluation (flags of `evaluate`).
#[derive(Debug, Clone, Default, PartialEq, clap::Args)]
pub struct PlannerOverrides {
    /// Planner ablation: the reverse process (default: eval.sampler).
    #[arg(long, value_enum)]
    pub sampler: Option<EvalSampler>,
    /// Planner ablation: DDIM reverse steps k.
    #[arg(long)]
    pub ddim_steps: Option<usize>,
    /// Planner ablation: minimum-temporal-distance guidance on or off.
    #[arg(long, value_parser = on_off)]
    pub guidance: Option<bool>,
    /// Planner ablation: Δ_target / Δ_max of the guidance, in (0, 1] (turns the guidance on unless
    /// --guidance says off).
    #[arg(long)]
    pub delta_target: Option<f64>,
    /// δ: the squared distance at which a milestone counts as reached (default: eval.delta).
    #[arg(long)]
    pub delta: Option<f64>,
    /// τ_lim: steps before a milestone is given up (default: eval.tau_lim).
    #[arg(long)]
    pub tau_lim: Option<usize>,
    /// When the agent moves on to the next milestone (default: eval.milestone_rule).
    #[arg(long, value_enum)]
    pub milestone_rule: Option<MilestoneRule>,
    /// How the skill decoder's output becomes an action (default: eval.skill_action).
    #[arg(long, value_enum)]
    pub skill_action: Option<SkillAction>,
    /// Planned milestones snapped to the nearest training frame's code, on or off (default:
    /// eval.snap_milestones).
    #[arg(long, value_parser = on_off)]
    pub snap_milestones: Option<bool>,
    /// DTAMP + Replanning: what a fresh plan keeps, "budget" or "planned" (default: eval.replan_rows).
    #[arg(long, value_enum)]
    pub replan_rows: Option<ReplanRows>,
    /// DTAMP + Replanning: re-plan when a milestone is reached, or only when a target times out
    /// (default: eval.replan_on).
    #[arg(long, value_enum)]
    pub replan_on: Option<crate::config::ReplanOn>,
    /// Plans sampled per pair, the best by --plan-score kept (default: eval.plan_candidates, else
    /// the networks' planner.candidates; more than 1 needs a state-space planner).
    #[arg(long)]
    pub plan_candidates: Option<usize>,
    /// How those candidates are ranked (default: eval.plan_score, else planner.candidate_score).
    #[arg(long, value_enum)]
    pub plan_score: Option<crate::nn::config::CandidateScore>,
    /// A length-conditioned planner's k̂: the smallest k whose cumulative head probability reaches
    /// this quantile, in (0, 1] (default: eval.length_quantile, else planner.length_quantile, else
    /// the head's most probable k).
    #[arg(long)]
    pub length_quantile: Option<f64>,
}

/// `on` / `off` for a boolean flag.
fn on_off(s: &str) -> Result<bool, String> {
    match s {
        "on" => Ok(true),
        "off" => Ok(false),
        _ => Err(format!("{s:?}: expected on or off")),
    }
}

/// The run's config with the command line's overrides applied (and validated). Without
/// `--agent`, runs of a baseline method are evaluated by that baseline's agent.
pub fn eval_config(cfg: &Config, o: &EvalOpts) -> Result<EvalConfig> {
    let mut e = cfg.eval.clone();
    e.agent = cfg.train.method.default_agent(e.agent);
    let p = &o.planner;
    if let Some(s) = p.sampler {
        e.sampler = s;
    }
    if let Some(k) = p.ddim_steps {
        if k == 0 {
            bail!("--ddim-steps must be ≥ 1");
        }
        e.ddim_steps = Some(k);
    }
    if let Some(d) = p.delta_target {
        if !(d.is_finite() && d > 0.0 && d <= 1.0) {
            bail!("--delta-target {d}: Δ_target / Δ_max must be in (0, 1]");
        }
        e.delta_target = Some(d);
        e.guidance = Some(true);
    }
    if let Some(g) = p.guidance {
        e.guidance = Some(g);
    }
    if let Some(d) = p.delta {
        if !(d.is_finite() && d > 0.0) {
            bail!("--delta {d}: δ must be a positive number");
        }
        e.delta = d;
    }
    if let Some(t) = p.tau_lim {
        if t == 0 {
            bail!("--tau-lim must be ≥ 1");
        }
        e.tau_lim = t;
    }
    if let Some(a) = p.skill_action {
        e.skill_action = a;
    }
    if let Some(r) = p.milestone_rule {
        e.milestone_rule = r;
    }
    if let Some(s) = p.snap_milestones {
        e.snap_milestones = s;
    }
    if let Some(r) = p.replan_rows {
        e.replan_rows = r;
    }
    if let Some(r) = p.replan_on {
        e.replan_on = r;
    }
    if let Some(n) = p.plan_candidates {
        if !(1..=64).contains(&n) {
            bail!("--plan-candidates {n}: must be in 1..=64");
        }
        e.plan_candidates = Some(n);
    }
    if let Some(score) = p.plan_score {
        e.plan_score = Some(score);
    }
    if let Some(q) = p.length_quantile {
        if !(q.is_finite() && q > 0.0 && q <= 1.0) {
            bail!("--length-quantile {q}: must be in (0, 1]");
        }
        e.length_quantile = Some(q);
    }
    if let Some(n) = o.rollouts {
        e.rollouts = Some(n);
    }
    if let Some(p) = o.protocol {
        e.protocol = p;
    }
    if let Some(order) = o.pair_order {
        e.pair_order = order;
    }
    if let Some(t) = &o.tasks {
        e.tasks = t.clone();
    }
    if let Some(a) = o.agent {
        e.agent = a;
    }
    if let Some(w) = o.workers {
        if !(1..=64).contains(&w) {
            bail!("--workers {w}: must be in 1..=64");
        }
        e.workers = w;
    }
    if e.rollouts == Some(0) {
        bail!("--rollouts must be ≥ 1");
    }
    if let Some(n) = e.tasks.iter().find(|n| !(1..=3).contains(*n)) {
        bail!("--tasks: {n} is not a number of tasks (1, 2 or 3)");
    }
    Ok(e)
}

/// `k` of the length-sorted one-task `pairs`, taken round-robin over their tasks (in task order),
/// each task's shortest first, so that no task fills the budget alone.
fn round_robin_by_task(pairs: &[Pair], k: usize) -> Vec<Pair> {
    let mut by_task: std::collections::BTreeMap<u64, std::collections::VecDeque<Pair>> = Default::default();
    for p in pairs {
        by_task.entry(p.tasks).or_default().push_back(*p);
    }
    let mut out = Vec::with_capacity(k);
    while out.len() < k {
        for queue in by_task.values_mut() {
            if let Some(p) = queue.pop_front()
                && out.len() < k
            {
                out.push(p);
            }
        }
    }
    out
}

/// The validation pairs of `e.protocol`, per number of tasks: every window pair (or `e.rollouts`
/// of them, spread evenly over the index), or the reference protocol's pairs in `e.pair_order`;
/// an error names the dataset when the index has none for a requested number.
/// With `only_task`, only pairs whose targets include that task (an unknown name is an error).
pub fn select_pairs(ds: &Dataset, e: &EvalConfig, only_task: Option<&str>) -> Result<Vec<Pair>> {
    let only = only_task.map(crate::sim::tasks::task_id).transpose()?;
    let index = match e.protocol {
        Protocol::Windows => &ds.meta.window_pairs,
        Protocol::Reference => &ds.meta.pairs,
    };
    let mut out = Vec::new();
    for &n in &e.tasks {
        // The window index is sorted by (n, start); the reference index by (n, length, start):
        // shortest first, as the reference runs them.
        let all: Vec<Pair> = index
            .iter()
            .copied()
            .filter(|p| p.n_tasks as usize == n && only.is_none_or(|t| TaskSet(p.tasks).contains(t)))
            .collect();
        if all.is_empty() {
            bail!(
                "{}: the {} index holds no pair with exactly {n} task{}{} (collect more validation play)",
                ds.dir.join(crate::data::store::META_FILE).display(),
                e.protocol.name(),
                if n > 1 { "s" } else { "" },
                only_task.map(|t| format!(" including {t}")).unwrap_or_default()
            );
        }
        match e.protocol {
            Protocol::Windows => {
                let k = e.rollouts.unwrap_or(all.len()).min(all.len());
                out.extend((0..k).map(|i| all[i * all.len() / k]));
            }
            Protocol::Reference => {
                let k = e.rollouts.unwrap_or(REFERENCE_ROLLOUTS).min(all.len());
                match e.pair_order {
                    PairOrder::PerTask if n == 1 => out.extend(round_robin_by_task(&all, k)),
                    PairOrder::Shortest | PairOrder::PerTask => out.extend_from_slice(&all[..k]),
                    PairOrder::Spread => out.extend((0..k).map(|i| all[i * all.len() / k])),
                }
            }
        }
    }
    Ok(out)
}

/// The check `calvin-train` runs before training when it will evaluate: the run's `[eval]` finds its
/// pairs in the dataset (the same selection the closing evaluation makes).
pub fn check_closing_pairs(cfg: &Config, ds: &Dataset) -> Result<()> {
    select_pairs(ds, &cfg.eval, None).map(|_| ()).context("train.evaluate = true: the closing evaluation's pairs")
}

/// Refuses a dataset whose states or images a run (or this build) cannot use, naming the
/// difference: another scene, another controller, another image size or state layout.
pub fn check_compatible(run_cfg: &Config, ds: &Dataset, what: &str) -> Result<()> {
    let file = ds.dir.join(crate::data::store::META_FILE);
    let ours = crate::data::store::scene_id();
    if ds.meta.scene_id != ours {
        bail!(
            "{}: {what} was recorded in another scene (scene id {}; this build's scene is {ours})",
            file.display(),
            ds.meta.scene_id
        );
    }
    let theirs = Config::from_toml_str(&ds.meta.config, &format!("{} (attribute config)", file.display()))
        .with_context(|| format!("{}: the generating configuration of {what}", file.display()))?;
    let (a, b) = (&run_cfg.sim, &theirs.sim);
    let diffs: Vec<String> = [
        ("substeps", a.substeps as f64, b.substeps as f64),
        ("max_rel_pos", a.max_rel_pos, b.max_rel_pos),
        ("max_rel_orn", a.max_rel_orn, b.max_rel_orn),
        ("max_joint_vel", a.max_joint_vel, b.max_joint_vel),
        ("ik_iterations", a.ik_iterations as f64, b.ik_iterations as f64),
        ("ik_damping", a.ik_damping, b.ik_damping),
        ("ik_null_gain", a.ik_null_gain, b.ik_null_gain),
        ("settle_steps", a.settle_steps as f64, b.settle_steps as f64),
    ]
    .into_iter()
    .filter(|(_, x, y)| x != y)
    .map(|(k, x, y)| format!("sim.{k} = {y} (the run's: {x})"))
    .chain((a.workspace_min != b.workspace_min || a.workspace_max != b.workspace_max).then(|| {
        format!(
            "sim.workspace = {:?}..{:?} (the run's: {:?}..{:?})",
            b.workspace_min, b.workspace_max, a.workspace_min, a.workspace_max
        )
    }))
    .collect();
    if !diffs.is_empty() {
        bail!("{}: {what} was recorded with another controller: {}", file.display(), diffs.join(", "));
    }
    if ds.meta.static_size != run_cfg.collect.static_size {
        bail!(
            "{}: {what} stores {} px static images, the run was trained on {} px (collect.static_size)",
            file.display(),
            ds.meta.static_size,
            run_cfg.collect.static_size
        );
    }
    Ok(())
}

/// The planner variant in words, when it differs from the run's own evaluation settings
/// (e.g. "DDPM-300", "DDIM-5", "guidance Δ_target 0.1", "no guidance"); empty otherwise.
fn planner_variant(nn: &PlannerConfig, steps: usize, e: &EvalConfig, run: &EvalConfig) -> Vec<String> {
    let (p, base) = (e.planner(nn), run.planner(nn));
    let mut v = Vec::new();
    if p.sampler != base.sampler || (p.sampler == SamplerKind::Ddim && p.ddim_steps != base.ddim_steps) {
        v.push(match p.sampler {
            SamplerKind::Ddpm => format!("DDPM-{steps}"),
            SamplerKind::Ddim => format!("DDIM-{}", p.ddim_steps),
            SamplerKind::PaperEq10 => format!("eq. 10-{steps}"),
        });
    }
    if p.guidance != base.guidance || (p.guidance && p.delta_target != base.delta_target) {
        v.push(if p.guidance { format!("guidance Δ_target {}", p.delta_target) } else { "no guidance".into() });
    }
    if e.delta != run.delta {
        v.push(format!("δ {}", e.delta));
    }
    if e.tau_lim != run.tau_lim {
        v.push(format!("τ_lim {}", e.tau_lim));
    }
    if e.milestone_rule != run.milestone_rule {
        v.push(format!("{:?} milestone rule", e.milestone_rule).to_lowercase());
    }
    if e.snap_milestones != run.snap_milestones {
        v.push(if e.snap_milestones { "snapped to the data" } else { "not snapped" }.into());
    }
    if e.replan_rows != run.replan_rows {
        v.push(format!(
            "re-plans keep the {} rows",
            if e.replan_rows == ReplanRows::Planned { "planned" } else { "budgeted" }
        ));
    }
    if e.replan_on != run.replan_on {
        v.push(format!("re-plans on {:?}", e.replan_on).to_lowercase());
    }
    if e.plan_candidates != run.plan_candidates {
        v.push(format!("best of {} plans", e.plan_candidates.unwrap_or(1)));
    }
    if e.plan_score != run.plan_score {
        v.push(format!("plans ranked by {:?}", e.plan_score.unwrap_or_default()).to_lowercase());
    }
    if let Some(q) = e.length_quantile.filter(|_| e.length_quantile != run.length_quantile) {
        v.push(format!("length quantile {q}"));
    }
    v.extend(skill_action_variant(e, run));
    v
}

/// "skill action mode" when the decoder's action rule differs from the run's own.
fn skill_action_variant(e: &EvalConfig, run: &EvalConfig) -> Option<String> {
    (e.skill_action != run.skill_action).then(|| format!("skill action {}", e.skill_action.name()))
}

/// The report label of an agent on a run of `method` (e.g. "DTAMP−LMP + Replanning").
pub fn agent_label(method: Method, kind: AgentKind) -> String {
    let base = match method {
        Method::DtampNoLmp => "DTAMP−LMP",
        Method::DtampNoRecon => "DTAMP−Recon",
        Method::DtampNoGcil => "DTAMP−GCIL",
        Method::Dtamp | Method::Gcbc | Method::PlayLmp => "DTAMP",
    };
    match kind {
        AgentKind::Gcbc => "GCBC".into(),
        AgentKind::PlayLmp => "Play-LMP".into(),
        AgentKind::Replay => "replay (open loop)".into(),
        AgentKind::Random => "random".into(),
        AgentKind::Zero => "zero (no motion)".into(),
        AgentKind::SkillReplay => "skill replay (recorded skills, closed loop)".into(),
        AgentKind::Dtamp => base.into(),
        AgentKind::DtampReplan => format!("{base} + Replanning"),
        AgentKind::DtampNoPlanner => format!("{base} without planner"),
        AgentKind::DtampRecorded => format!("{base} with recorded milestones"),
        AgentKind::DtampStraight => format!("{base} with straight-line milestones"),
        AgentKind::DtampReceding => format!("{base} + receding-horizon replanning"),
    }
}

/// "DTAMP [DDPM-300, δ 0.5]": an agent's label with its evaluation variant, if any.
fn with_variant(label: String, variant: &[String]) -> String {
    if variant.is_empty() { label } else { format!("{label} [{}]", variant.join(", ")) }
}

/// The specs of `pairs` with the configured horizons; the first `keep` keep their frames.
pub fn specs(pairs: &[Pair], e: &EvalConfig, keep: usize) -> Vec<RolloutSpec> {
    pairs
        .iter()
        .enumerate()
        .map(|(i, &pair)| RolloutSpec {
            pair,
            horizon: e.horizons[(pair.n_tasks as usize).clamp(1, 3) - 1],
            keep_frames: i < keep,
        })
        .collect()
}

/// The configuration an evaluation runs with and where its pairs come from: the run's, or for a
/// trivial agent without a run the dataset's own generating configuration.
fn eval_setup(o: &EvalOpts) -> Result<(Config, PathBuf)> {
    let pairs_dir = o.pairs_from.clone().or_else(|| o.dataset.clone());
    match &o.run {
        Some(run) => {
            let cfg = crate::run::run_config(run)?;
            let dir = pairs_dir.unwrap_or_else(|| PathBuf::from(&cfg.train.dataset));
            Ok((cfg, dir))
        }
        None => {
            let agent = o.agent.unwrap_or(AgentKind::Dtamp);
            if !agent.is_trivial() {
                bail!("--agent {}: needs a trained run (--run runs/NAME)", agent.name());
            }
            let Some(dir) = pairs_dir else {
                bail!("--agent {} without --run needs the dataset to score (--dataset DIR)", agent.name())
            };
            let meta = crate::data::store::read_meta(&dir)?;
            let file = dir.join(crate::data::store::META_FILE);
            let mut cfg = Config::from_toml_str(&meta.config, &format!("{} (attribute config)", file.display()))?;
            cfg.train.dataset = dir.display().to_string();
            cfg.eval.agent = agent;
            Ok((cfg, dir))
        }
    }
}

/// Runs the evaluation and writes the report; returns it.
pub fn evaluate(o: &EvalOpts) -> Result<Report> {
    let (cfg, data_dir) = eval_setup(o)?;
    let e = eval_config(&cfg, o)?;
    let ds = Dataset::open(&data_dir).with_context(|| match &o.run {
        Some(r) => format!("the evaluation dataset of {}", r.display()),
        None => "the evaluation dataset".to_string(),
    })?;
    let what = if o.pairs_from.is_some() { "the held-out dataset" } else { "the evaluation dataset" };
    check_compatible(&cfg, &ds, what)?;
    let pairs = select_pairs(&ds, &e, o.only_task.as_deref())?;
    // Another protocol or pair order than the run's is another benchmark: its own label and folder.
    let mut protocol: Vec<String> = Vec::new();
    if e.protocol != cfg.eval.protocol {
        protocol.push(format!("{} protocol", e.protocol.name()));
    }
    if e.protocol == Protocol::Reference && e.pair_order != cfg.eval.pair_order {
        protocol.push(format!("pairs {}", e.pair_order.name()));
    }
    if let Some(d) = &o.pairs_from {
        protocol.push(format!("pairs from {}", dir_name(d)));
    }
    let mut cfg = cfg;
    cfg.eval = e.clone();
    if let Some(p) = o.random_action_prob {
        cfg.sim.random_action_prob = p;
    }
    cfg.validate("the evaluation's settings (the run's config and the command line)")?;
    let method = cfg.train.method;
    let run = o.run.as_deref();
    let built = crate::agent::factory::make_agent(&crate::agent::factory::Setup {
        kind: e.agent,
        method,
        run,
        ds: &ds,
        pairs: &pairs,
        eval: &e,
        seed: o.seed,
        device: &o.device,
    })?;
    let mut agent = built.agent;
    let obs = built.nn.as_ref().map(|nn| nn.obs);
    // The agent's variant against the run's own evaluation settings (planner, δ, τ_lim, skill
    // action), then the protocol's.
    let own: Vec<String> = match (&built.nn, &built.run_eval) {
        (Some(nn), Some(run_eval)) => match e.agent {
            AgentKind::PlayLmp | AgentKind::SkillReplay => skill_action_variant(&e, run_eval).into_iter().collect(),
            AgentKind::Gcbc => vec![],
            _ => planner_variant(&nn.planner, nn.diffusion.steps, &e, run_eval),
        },
        _ => vec![],
    };
    let variant: Vec<String> = own.into_iter().chain(protocol).collect();
    let gifs = if e.agent.is_trivial() { 0 } else { e.gif_rollouts };
    if !e.agent.is_trivial() {
        agent.set_name(with_variant(agent_label(method, e.agent), &variant));
    }
    // The report's label: the agent (with its variant), and the robustness experiment's noise level
    // when there is one (so that `compare` keeps runs at different p apart).
    let p = cfg.sim.random_action_prob;
    let name =
        if e.agent.is_trivial() { with_variant(agent.name().to_string(), &variant) } else { agent.name().into() };
    let label = if p > 0.0 { format!("{name} [random actions p = {p}]") } else { name };
    let out = match (&o.out, run) {
        (Some(out), _) => out.clone(),
        (None, Some(run)) => default_out(run, e.agent, method, &variant, p),
        (None, None) => {
            default_out(&Path::new("runs/baselines").join(dir_name(&data_dir)), e.agent, method, &variant, p)
        }
    };
    // The output folder is made, proven writable and locked before the rollouts, not after them.
    let _lock = crate::util::lock::FolderLock::acquire(&out, "evaluate")
        .with_context(|| format!("the report folder {}", out.display()))?;
    println!("evaluating {label} on {} {} pairs from {}", pairs.len(), e.protocol.name(), data_dir.display());
    let t0 = Instant::now();
    let run_name = run.map_or_else(|| "(none)".to_string(), |r| r.display().to_string());
    // Each finished rollout is appended to the journal (and its GIF written) at once; an
    // interrupted evaluation started again with the same key runs only the rollouts not recorded.
    let specs = specs(&pairs, &e, gifs);
    ds.check_finite(specs.iter().map(|s| s.pair.start))?;
    let data_name = data_dir.display().to_string();
    let key = journal::JournalKey {
        label: &label,
        run: &run_name,
        checkpoints: journal::checkpoint_files(run),
        dataset: &data_name,
        seed: o.seed,
        eval: &e,
        random_action_prob: p,
        rollouts: journal::JournalKey::rollouts_of(&specs),
    };
    let (mut journal, mut done) = journal::Journal::open(&out.join(journal::JOURNAL_FILE), &key)?;
    if !done.is_empty() {
        println!("resuming: {} of {} rollouts already recorded in {}", done.len(), specs.len(), out.display());
    }
    let todo: Vec<usize> = (0..specs.len()).filter(|i| !done.contains_key(i)).collect();
    let static_size = ds.meta.static_size;
    let mut plans = if o.record_plans { Some(dump::PlanLog::create(&out.join(dump::PLAN_LOG))?) } else { None };
    let fresh = run_some_rollouts(&cfg, &ds, &specs, &todo, agent.as_mut(), o.show_progress, &mut |i, r| {
        if !r.frames.is_empty() {
            dump::write_gif(&out.join(format!("rollout_{i}.gif")), r, static_size)?;
        }
        if let Some(log) = plans.as_mut() {
            log.append(i, r)?;
        }
        journal.append(i, r)
    })?;
    done.extend(fresh);
    let records: Vec<RolloutRecord> = done.into_values().collect();
    let mut report = Report::new(
        &label,
        &run_name,
        &data_dir.display().to_string(),
        o.seed,
        &e,
        strip_frames(records),
        t0.elapsed().as_secs_f64(),
    );
    report.obs = obs.map(|m| m.name().to_string());
    report.held_out = o.pairs_from.is_some();
    report.write(&out)?;
    journal.finish()?;
    println!("{}", summary_line(&report));
    println!("report: {}", out.join("report.md").display());
    if report.sim_errors > 0 {
        bail!(
            "{} of {} rollouts were stopped by the simulator (counted as failures in {}; see the warnings above)",
            report.sim_errors,
            report.rollouts.len(),
            out.join("report.md").display()
        );
    }
    Ok(report)
}

/// The last component of a folder path (for labels and folder names).
fn dir_name(p: &Path) -> String {
    p.file_name().map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().to_string())
}

/// `<run>/eval` for the run's own agent, else `<run>/eval-<agent>[-<variant>][-p<prob>]`.
fn default_out(run: &Path, agent: AgentKind, method: Method, variant: &[String], p: f64) -> PathBuf {
    let mut name = String::from("eval");
    if agent != method.default_agent(AgentKind::Dtamp) {
        name += &format!("-{}", agent.name());
    }
    for v in variant {
        let slug: String = v
            .chars()
            .filter_map(|c| match c {
                'a'..='z' | 'A'..='Z' | '0'..='9' | '.' => Some(c.to_ascii_lowercase()),
                'δ' => Some('d'),
                'τ' => Some('t'),
                ' ' | '-' => Some('-'),
                _ => None,
            })
            .collect();
        name += &format!("-{}", slug.replace("--", "-"));
    }
    if p > 0.0 {
        name += &format!("-p{p}");
    }
    run.join(name)
}

fn strip_frames(mut records: Vec<RolloutRecord>) -> Vec<RolloutRecord> {
    for r in &mut records {
        r.frames = Vec::new();
        r.goal_image = Vec::new();
    }
    records
}

/// "1 task 82.0 % | 2 tasks …" for the log.
pub fn summary_line(r: &Report) -> String {
    r.by_tasks
        .iter()
        .map(|t| format!("{}: {:.1} % of {}", report::tasks_label(t.n_tasks), 100.0 * t.rate.rate, t.rate.rollouts))
        .collect::<Vec<_>>()
        .join(" | ")
}

/// `dtamp dump-milestones` options.
#[derive(Debug, Clone)]
pub struct DumpOpts {
    pub run: PathBuf,
    /// Output folder (default: `<run>/milestones`).
    pub out: Option<PathBuf>,
    pub dataset: Option<PathBuf>,
    /// Pairs to dump.
    pub pairs: usize,
    /// Number of tasks of the dumped pairs.
    pub tasks: usize,
    pub seed: u64,
    pub device: Device,
    pub show_progress: bool,
}

/// Runs the run's DTAMP agent on `pairs` validation pairs and writes, per pair, the milestone strip
/// (`strip_<i>.png`) and the rollout GIF (`rollout_<i>.gif`). Returns the strip paths.
pub fn dump_milestones(o: &DumpOpts) -> Result<Vec<PathBuf>> {
    let mut cfg = crate::run::run_config(&o.run)?;
    if !(1..=3).contains(&o.tasks) {
        bail!("--tasks: {} is not a number of tasks (1, 2 or 3)", o.tasks);
    }
    if o.pairs == 0 {
        bail!("--pairs must be ≥ 1");
    }
    let mut e = cfg.eval.clone();
    e.tasks = vec![o.tasks];
    e.rollouts = Some(o.pairs);
    if !matches!(e.agent, AgentKind::Dtamp | AgentKind::DtampReplan) {
        e.agent = AgentKind::Dtamp;
    }
    cfg.eval = e.clone();
    let data_dir = o.dataset.clone().unwrap_or_else(|| PathBuf::from(&cfg.train.dataset));
    let ds = Dataset::open(&data_dir)?;
    check_compatible(&cfg, &ds, "the dataset")?;
    let pairs = select_pairs(&ds, &e, None)?;
    let (_, policy) = crate::run::load_policy(&o.run, &o.device)?;
    if policy.dtamp.decoder.is_none() {
        bail!("{}: a state-mode run has no image decoder to dump milestones with", o.run.display());
    }
    // The output folder is made (and locked) before the rollouts, not after them.
    let out = o.out.clone().unwrap_or_else(|| o.run.join("milestones"));
    let _lock = crate::util::lock::FolderLock::acquire(&out, "dump-milestones")?;
    let label = agent_label(cfg.train.method, e.agent);
    let mut agent = crate::agent::factory::dtamp_agent(policy, &e, o.seed, &label);
    let records = run_rollouts(&cfg, &ds, &specs(&pairs, &e, pairs.len()), &mut agent, o.show_progress)?;
    let size = ds.meta.static_size as usize;
    let mut paths = Vec::new();
    for (i, r) in records.iter().enumerate() {
        let decoded = dump::decode_plan(agent.policy(), &r.plan)?.unwrap_or_default();
        let path = out.join(format!("strip_{i}.png"));
        dump::write_strip(&path, r, &decoded, size)?;
        dump::write_gif(&out.join(format!("rollout_{i}.gif")), r, size as u32)?;
        println!(
            "{}: pair {}→{} ({}), {} after {} steps, {} switches",
            path.display(),
            r.start,
            r.end,
            r.tasks.join(", "),
            if r.success { "success" } else { "failure" },
            r.steps,
            r.switches.len()
        );
        paths.push(path);
    }
    Ok(paths)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(start: usize, len: usize, task: u32) -> Pair {
        Pair { start, end: start + len, n_tasks: 1, tasks: 1 << task }
    }

    #[test]
    fn per_task_order_takes_each_tasks_shortest_in_turn() {
        // Length-sorted, as the index: task 0 owns the four shortest pairs.
        let pairs =
            [pair(0, 11, 0), pair(20, 11, 0), pair(40, 12, 0), pair(60, 12, 0), pair(80, 30, 2), pair(120, 40, 5)];
        let got: Vec<(usize, u64)> = round_robin_by_task(&pairs, 5).iter().map(|p| (p.start, p.tasks)).collect();
        // Round 1: each task's shortest (task order 0, 2, 5); round 2: task 0's next ones.
        assert_eq!(got, vec![(0, 1), (80, 4), (120, 32), (20, 1), (40, 1)]);
        // Shortest first would have taken task 0 alone.
        assert!(pairs[..4].iter().all(|p| p.tasks == 1));
        assert_eq!(round_robin_by_task(&pairs, 6).len(), 6);
    }
}
