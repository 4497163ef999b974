//! The agent factory: the agent of an `eval.agent` kind on a trained run (or none, for the trivial
//! agents), its per-pair data prepared for the evaluated pairs.

use super::dtamp::{DtampAgent, DtampPolicy, PlanMode};
use super::milestones::TrackerParams;
use super::play_lmp::PlayLmpAgent;
use super::replay::ReplayAgent;
use super::skill_replay::SkillReplayAgent;
use super::trivial::{RandomAgent, ZeroAgent};
use super::{Agent, Observation, recorded_observation};
use crate::config::{AgentKind, EvalConfig, Method};
use crate::data::store::{Dataset, Pair};
use crate::nn::config::{CandidateScore, NnConfig};
use anyhow::{Result, anyhow, bail};
use burn::prelude::Device;
use std::path::Path;

/// What an agent is built from.
pub struct Setup<'a> {
    pub kind: AgentKind,
    /// The run's method (`train.method`).
    pub method: Method,
    /// The trained run; `None` for the trivial agents.
    pub run: Option<&'a Path>,
    pub ds: &'a Dataset,
    /// The evaluated pairs, in rollout order (`Episode::id`).
    pub pairs: &'a [Pair],
    pub eval: &'a EvalConfig,
    pub seed: u64,
    pub device: &'a Device,
}

/// A built agent, with the networks and the run's own `[eval]` settings behind it (for the report).
pub struct Built {
    pub agent: Box<dyn Agent>,
    pub nn: Option<NnConfig>,
    pub run_eval: Option<EvalConfig>,
}

pub fn make_agent(s: &Setup) -> Result<Built> {
    let e = s.eval;
    let needs_run = || s.run.ok_or_else(|| anyhow!("--agent {}: needs a trained run (--run)", s.kind.name()));
    let trivial = |agent: Box<dyn Agent>| Built { agent, nn: None, run_eval: None };
    Ok(match s.kind {
        AgentKind::Replay => trivial(Box::new(replay_agent(s.ds, s.pairs)?)),
        AgentKind::Random => trivial(Box::new(RandomAgent::new(s.seed))),
        AgentKind::Zero => trivial(Box::<ZeroAgent>::default()),
        AgentKind::PlayLmp => {
            let (run_cfg, policy) = crate::run::load_lmp(needs_run()?, s.device)?;
            let nn = policy.nn.clone();
            let agent = PlayLmpAgent::new(policy, e.skill_duration, e.skill_action, s.seed);
            Built { agent: Box::new(agent), nn: Some(nn), run_eval: Some(run_cfg.eval) }
        }
        AgentKind::SkillReplay => {
            let (run_cfg, policy) = crate::run::load_lmp(needs_run()?, s.device)?;
            let nn = policy.nn.clone();
            let agent =
                SkillReplayAgent::new(policy, s.ds, s.pairs, e.skill_duration, e.skill_action, s.seed, "skill replay")?;
            Built { agent: Box::new(agent), nn: Some(nn), run_eval: Some(run_cfg.eval) }
        }
        AgentKind::Dtamp
        | AgentKind::DtampReplan
        | AgentKind::DtampNoPlanner
        | AgentKind::DtampRecorded
        | AgentKind::DtampStraight
        | AgentKind::DtampReceding
        | AgentKind::Gcbc => {
            let run = needs_run()?;
            let (run_cfg, policy) = crate::run::load_policy(run, s.device)?;
            if s.kind == AgentKind::Gcbc && s.method != Method::Gcbc {
                bail!(
                    "{}: --agent gcbc needs a run trained with --method gcbc (this one: {})",
                    run.display(),
                    s.method.name()
                );
            }
            if s.method == Method::Gcbc && s.kind != AgentKind::Gcbc {
                bail!("{}: a gcbc run has no planner or skills; evaluate it with --agent gcbc", run.display());
            }
            let nn = policy.nn.clone();
            let mut agent = dtamp_agent(policy, e, s.seed, "DTAMP");
            if s.kind == AgentKind::DtampRecorded {
                agent = agent.with_recorded(recorded_milestones(s.ds, s.pairs, nn.obs, e.skill_duration)?);
            }
            if e.snap_milestones {
                agent = agent.with_bank(&training_frames(s.ds, nn.obs, SNAP_STRIDE)?)?;
            }
            let p = e.planner(&nn.planner);
            if p.candidates > 1 && p.candidate_score == CandidateScore::Support {
                agent = agent.with_support(&training_frames(s.ds, nn.obs, SNAP_STRIDE)?)?;
            }
            Built { agent: Box::new(agent), nn: Some(nn), run_eval: Some(run_cfg.eval) }
        }
    })
}

/// The DTAMP-network agent of a run (DTAMP, its ablations, GCBC); `label` names its reports.
pub fn dtamp_agent(policy: DtampPolicy, e: &EvalConfig, seed: u64, label: &str) -> DtampAgent {
    let planner = e.planner(&policy.nn.planner);
    let mode = match e.agent {
        AgentKind::DtampReplan => PlanMode::Replan,
        AgentKind::DtampRecorded => PlanMode::Recorded,
        AgentKind::DtampStraight => PlanMode::Straight,
        AgentKind::DtampReceding => PlanMode::Receding,
        AgentKind::DtampNoPlanner | AgentKind::Gcbc => PlanMode::None,
        AgentKind::Dtamp
        | AgentKind::Replay
        | AgentKind::PlayLmp
        | AgentKind::SkillReplay
        | AgentKind::Random
        | AgentKind::Zero => PlanMode::Once,
    };
    DtampAgent::new(policy, planner, TrackerParams::of(e), mode, e.skill_action, seed, label)
        .with_replan_on(e.replan_on)
}

/// `eval.snap_milestones`: every this many-th training frame is a milestone a plan can snap to.
pub const SNAP_STRIDE: usize = 4;

/// Every `stride`-th frame of the training episodes (not the validation play the pairs come from).
pub fn training_frames(ds: &Dataset, mode: crate::nn::config::ObsMode, stride: usize) -> Result<Vec<Observation>> {
    let frames: Vec<usize> = ds
        .meta
        .episodes
        .iter()
        .filter(|e| !e.validation)
        .flat_map(|e| (e.start..e.start + e.len).step_by(stride.max(1)))
        .collect();
    if frames.is_empty() {
        bail!("{}: no training episodes to snap milestones to", ds.dir.display());
    }
    frames.into_iter().map(|f| recorded_observation(ds, mode, f)).collect()
}

/// Each pair's recorded frames start + kD (k ≥ 1, before its end) as milestone observations, in
/// pair order (`Episode::id`).
pub fn recorded_milestones(
    ds: &Dataset,
    pairs: &[Pair],
    mode: crate::nn::config::ObsMode,
    spacing: usize,
) -> Result<Vec<Vec<Observation>>> {
    pairs
        .iter()
        .map(|p| {
            let frames = (p.start + spacing.max(1)..p.end).step_by(spacing.max(1));
            frames.map(|f| recorded_observation(ds, mode, f)).collect::<Result<Vec<_>>>()
        })
        .collect()
}

/// The replay agent for `pairs` (the actions executed at their frames, read from the dataset).
pub fn replay_agent(ds: &Dataset, pairs: &[Pair]) -> Result<ReplayAgent> {
    let mut actions = vec![[0.0; 7]; ds.frames()];
    for p in pairs {
        actions[p.start..p.end].copy_from_slice(&ds.exec_actions(p.start, p.end)?);
    }
    Ok(ReplayAgent::new(actions))
}
