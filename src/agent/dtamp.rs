//! The DTAMP agent (reference §1.2 and §5): plan milestones g_1 … g_goal once from (s_0, s_goal)
//! by latent diffusion, then at every step
//! 1. test whether a milestone is reached (δ) or the target timed out (τ_lim) — [`MilestoneTracker`];
//! 2. when the skill is due (every `skill_duration` steps or after a target change), ask the actor
//!    for a skill z = π_ψ(s, g^a_k);
//! 3. the frozen Play-LMP skill decoder turns (frames since the skill started, z) into a 7-d action.
//!
//! (Design notes: docs/design.md, "Module notes", `agent/dtamp.rs`.)

use super::milestones::{MilestoneTracker, TrackerParams};
use super::{
    Agent, AgentTrace, DecoderInput, Episode, Observation, SkillState, SlotRngs, actions_from, decode_step,
    observation_tensor, rows, to_vec,
};
use crate::config::ReplanOn;
use crate::data::normalize::MinMaxNormalizer;
use crate::nn::config::{NnConfig, ObsMode, PlanSpace, PlannerConfig};
use crate::nn::dtamp::Dtamp;
use crate::nn::models::lmp::{SkillAction, SkillDecoder};
use crate::nn::models::perception::Obs;
use anyhow::{Result, anyhow};
use burn::prelude::*;
use std::time::Instant;

/// How the agent uses the milestone planner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlanMode {
    /// Plan once per episode (the paper's DTAMP).
    Once,
    /// Re-plan the rest whenever a milestone is reached (DTAMP + Replanning).
    Replan,
    /// No planner: the only milestone is g_goal (the actor aims straight at the goal).
    None,
    /// A diagnostic instead of the planner: the milestones are the codes of the pair's recorded
    /// frames every `skill_duration` steps, then g_goal (set with [`DtampAgent::with_recorded`]).
    Recorded,
    /// A control instead of the planner: H − 1 milestones on the straight line from g_0 to g_goal,
    /// each half renormalised (the last is g_goal).
    Straight,
    /// Receding horizon (ours): at every skill refresh after the first step a fresh plan from g(s_t)
    /// to g_goal replaces the milestones, and the refreshed skill aims at its first one.
    Receding,
}

/// The trained networks the agent needs (inference copies, no autodiff).
pub struct DtampPolicy {
    pub nn: NnConfig,
    pub dtamp: Dtamp,
    /// The frozen Play-LMP decoder; `None` when the actor outputs raw actions.
    pub skill_decoder: Option<SkillDecoder>,
    /// State mode's input scaling (the training frames' min–max).
    pub state_norm: MinMaxNormalizer,
    pub device: Device,
}

struct Slot {
    start: Observation,
    /// The pair's recorded milestone frames (`PlanMode::Recorded` only).
    recorded: Vec<Observation>,
    goal: Observation,
    /// g_goal, kept for re-planning.
    g_goal: Vec<f32>,
    /// The goal in the planner's space (g_goal, or the normalised goal state), kept for re-planning.
    p_goal: Vec<f32>,
    tracker: Option<MilestoneTracker>,
    /// The current skill z.
    z: Vec<f32>,
    /// The skill decoder's recurrent state; `None` right after a refresh.
    hidden: SkillState,
    trace: AgentTrace,
}

pub struct DtampAgent {
    policy: DtampPolicy,
    planner: PlannerConfig,
    params: TrackerParams,
    mode: PlanMode,
    /// How the skill decoder's output becomes the action (`eval.skill_action`).
    action: SkillAction,
    /// When DTAMP + Replanning re-plans (`eval.replan_on`).
    replan_on: ReplanOn,
    slots: Vec<Option<Slot>>,
    /// Each rollout's planner noise and skill-action draws.
    rngs: SlotRngs,
    name: String,
    /// `PlanMode::Recorded`: each pair's recorded milestone frames, by `Episode::id`.
    recorded: Vec<Vec<Observation>>,
    /// `eval.snap_milestones`: the codes (N, D) of training frames that planned milestones snap to.
    bank: Option<Tensor<2>>,
    /// `planner.candidate_score = "support"`: the training frames' planning rows (N, C) that
    /// candidate plans are scored against.
    support: Option<Tensor<2>>,
}

impl DtampAgent {
    /// The agent; `name` labels its reports (e.g. "DTAMP", "DTAMP−LMP", "GCBC").
    pub fn new(
        policy: DtampPolicy,
        planner: PlannerConfig,
        mut params: TrackerParams,
        mode: PlanMode,
        action: SkillAction,
        seed: u64,
        name: &str,
    ) -> Self {
        if policy.skill_decoder.is_none() {
            // A raw action lasts one step: the actor is asked again every step.
            params.skill_duration = 1;
        }
        DtampAgent {
            policy,
            planner,
            params,
            mode,
            action,
            replan_on: ReplanOn::Reached,
            slots: Vec::new(),
            rngs: SlotRngs::new(seed, 0xD7A3),
            name: name.to_string(),
            recorded: Vec::new(),
            bank: None,
            support: None,
        }
    }

    /// DTAMP + Replanning re-plans on `on` (default: whenever a milestone is reached).
    pub fn with_replan_on(mut self, on: ReplanOn) -> Self {
        self.replan_on = on;
        self
    }

    /// Snaps every planned milestone but the goal to the nearest of these training frames' codes.
    pub fn with_bank(mut self, frames: &[Observation]) -> Result<Self> {
        self.bank = Some(self.frame_rows(frames, |d, obs| d.encode(obs)));
        Ok(self)
    }

    /// Candidate plans are scored against these training frames' planning rows
    /// (`planner.candidate_score = "support"`).
    pub fn with_support(mut self, frames: &[Observation]) -> Result<Self> {
        self.support = Some(self.frame_rows(frames, |d, obs| d.plan_rows(obs)));
        Ok(self)
    }

    /// `rows(dtamp, obs)` (B, 1, C) of every frame, in chunks of 1 024, as one (N, C) tensor.
    fn frame_rows(&self, frames: &[Observation], rows: impl Fn(&Dtamp, &Obs) -> Tensor<3>) -> Tensor<2> {
        let mut chunks = Vec::with_capacity(frames.len().div_ceil(1024));
        for chunk in frames.chunks(1024) {
            let obs = self.obs_tensor(&chunk.iter().collect::<Vec<_>>());
            chunks.push(rows(&self.policy.dtamp, &obs).squeeze_dim::<2>(1));
        }
        Tensor::cat(chunks, 0)
    }

    /// A plan (B, H−1, D) with its milestones but the last snapped to the bank, when there is one.
    fn snapped(&self, plan: Tensor<3>) -> Tensor<3> {
        let Some(bank) = &self.bank else { return plan };
        let [b, h, d] = plan.dims();
        if h < 2 {
            return plan;
        }
        let inner = crate::nn::dtamp::snap_to_bank(plan.clone().narrow(1, 0, h - 1).reshape([b * (h - 1), d]), bank);
        Tensor::cat(vec![inner.reshape([b, h - 1, d]), plan.narrow(1, h - 1, 1)], 1)
    }

    /// The recorded milestone frames of each pair (`recorded[Episode::id]`) for `PlanMode::Recorded`.
    pub fn with_recorded(mut self, recorded: Vec<Vec<Observation>>) -> Self {
        self.recorded = recorded;
        self
    }

    pub fn policy(&self) -> &DtampPolicy {
        &self.policy
    }

    /// A (B, 1, …) observation tensor.
    fn obs_tensor(&self, obs: &[&Observation]) -> Obs {
        observation_tensor(&self.policy.nn, &self.policy.state_norm, &self.policy.device, obs)
    }

    /// g(s) rows for observations.
    fn encode(&self, obs: &[&Observation]) -> Result<Vec<Vec<f32>>> {
        let t = self.obs_tensor(obs);
        to_vec(self.policy.dtamp.encode(&t).squeeze_dim::<2>(1)).map(|v| rows(&v, obs.len()))
    }

    /// The planner's start or goal rows for observations whose codes are `codes`: the codes
    /// themselves, or with `diffusion.space = "state"` the normalised states.
    fn plan_rows(&self, obs: &[&Observation], codes: &[Vec<f32>]) -> Result<Vec<Vec<f32>>> {
        match self.policy.nn.diffusion.space {
            PlanSpace::Code => Ok(codes.to_vec()),
            PlanSpace::State => to_vec(self.policy.dtamp.plan_rows(&self.obs_tensor(obs)).squeeze_dim::<2>(1))
                .map(|v| rows(&v, obs.len())),
        }
    }

    /// Plans (B, H−1) milestones between each planning-space (start, goal) pair of `slots`
    /// ([`DtampAgent::plan_rows`]).
    fn plan(&mut self, slots: &[usize], x0: &[Vec<f32>], goal: &[Vec<f32>]) -> Result<Vec<Vec<Vec<f32>>>> {
        let (b, c) = (x0.len(), x0[0].len());
        let dev = &self.policy.device;
        let t = |v: &[Vec<f32>]| Tensor::<2>::from_data(TensorData::new(v.concat(), [b, c]), dev);
        let (dtamp, planner) = (&self.policy.dtamp, &self.planner);
        let support = self.support.as_ref();
        let x = self.rngs.noise(slots, |noise| dtamp.sample_plan(t(x0), t(goal), planner, noise, support))?;
        let plan = self.snapped(dtamp.milestones_of(x.clone()));
        let [_, h, d] = plan.dims();
        let v = plan.try_into_vec_as::<f32>().map_err(|e| anyhow!("reading the plan: {e:?}"))?;
        let [_, hx, c] = x.dims();
        let vx = x.try_into_vec_as::<f32>().map_err(|e| anyhow!("reading the planned rows: {e:?}"))?;
        for (&s, p) in slots.iter().zip(vx.chunks(hx * c)) {
            if let Some(slot) = self.slots[s].as_mut().filter(|sl| sl.trace.planned.is_empty()) {
                slot.trace.planned = rows(p, hx);
            }
        }
        Ok(v.chunks(h * d).map(|p| rows(p, h)).collect())
    }

    /// The straight-line control's (B, H−1) milestones between each (g_0, g_goal) pair.
    fn straight(&self, g0: &[Vec<f32>], goal: &[Vec<f32>]) -> Result<Vec<Vec<Vec<f32>>>> {
        let (b, d) = (g0.len(), g0[0].len());
        let (h, dev) = (self.policy.nn.diffusion.horizon, &self.policy.device);
        let t = |v: &[Vec<f32>]| Tensor::<2>::from_data(TensorData::new(v.concat(), [b, d]), dev);
        let line = self.snapped(crate::nn::dtamp::straight_line(t(g0), t(goal), h, self.policy.nn.half_dim()));
        let v = to_vec(line.reshape([b * (h - 1), d]))?;
        Ok(v.chunks((h - 1) * d).map(|p| rows(p, h - 1)).collect())
    }

    /// Makes the initial plans of slots that have none yet, in one batch.
    fn plan_pending(&mut self, slots: &[usize]) -> Result<()> {
        let pending: Vec<usize> =
            slots.iter().copied().filter(|&s| self.slots[s].as_ref().is_some_and(|x| x.tracker.is_none())).collect();
        if pending.is_empty() {
            return Ok(());
        }
        let t0 = Instant::now();
        let (starts, goals): (Vec<Observation>, Vec<Observation>) = pending
            .iter()
            .map(|&s| {
                let x = self.slots[s].as_ref().expect("active slot");
                (x.start.clone(), x.goal.clone())
            })
            .unzip();
        let (start_refs, goal_refs): (Vec<&Observation>, Vec<&Observation>) =
            (starts.iter().collect(), goals.iter().collect());
        let g0 = self.encode(&start_refs)?;
        let gg = self.encode(&goal_refs)?;
        let pg = self.plan_rows(&goal_refs, &gg)?;
        let plans = match self.mode {
            PlanMode::None => gg.iter().map(|g| vec![g.clone()]).collect(),
            PlanMode::Once | PlanMode::Replan | PlanMode::Receding => {
                let p0 = self.plan_rows(&start_refs, &g0)?;
                self.plan(&pending, &p0, &pg)?
            }
            PlanMode::Straight => self.straight(&g0, &gg)?,
            PlanMode::Recorded => {
                let frames: Vec<&Observation> =
                    pending.iter().flat_map(|&s| &self.slots[s].as_ref().expect("active slot").recorded).collect();
                let mut codes = if frames.is_empty() { vec![] } else { self.encode(&frames)? }.into_iter();
                pending
                    .iter()
                    .zip(&gg)
                    .map(|(&s, g)| {
                        let n = self.slots[s].as_ref().expect("active slot").recorded.len();
                        let mut plan: Vec<Vec<f32>> = codes.by_ref().take(n).collect();
                        plan.push(g.clone());
                        plan
                    })
                    .collect()
            }
        };
        let share = t0.elapsed().as_secs_f64() / pending.len() as f64;
        for (((&s, plan), g_goal), p_goal) in pending.iter().zip(plans).zip(gg).zip(pg) {
            let x = self.slots[s].as_mut().expect("active slot");
            x.p_goal = p_goal;
            x.trace.plan = plan.clone();
            x.trace.plan_s += share;
            x.trace.plans += (self.mode != PlanMode::None) as usize;
            x.g_goal = g_goal;
            x.tracker = Some(MilestoneTracker::new(plan, self.params));
        }
        Ok(())
    }
}

fn tracker(a: &mut DtampAgent, s: usize) -> &mut MilestoneTracker {
    a.slots[s].as_mut().and_then(|x| x.tracker.as_mut()).expect("planned slot")
}

impl Agent for DtampAgent {
    fn name(&self) -> &str {
        &self.name
    }

    fn set_name(&mut self, name: String) {
        self.name = name;
    }

    fn needs_images(&self) -> bool {
        self.policy.nn.obs == ObsMode::Rgb
    }

    fn begin(&mut self, slot: usize, episode: Episode, start: &Observation, goal: &Observation) -> Result<()> {
        if self.slots.len() <= slot {
            self.slots.resize_with(slot + 1, || None);
        }
        let recorded = match self.mode {
            PlanMode::Recorded => self.recorded.get(episode.id).cloned().ok_or_else(|| {
                anyhow!(
                    "recorded milestones: no recorded frames for pair {} ({}→{})",
                    episode.id,
                    episode.start,
                    episode.end
                )
            })?,
            _ => Vec::new(),
        };
        self.rngs.begin(slot, &episode);
        self.slots[slot] = Some(Slot {
            start: start.clone(),
            recorded,
            goal: goal.clone(),
            g_goal: Vec::new(),
            p_goal: Vec::new(),
            tracker: None,
            z: Vec::new(),
            hidden: None,
            trace: AgentTrace::default(),
        });
        Ok(())
    }

    fn act(&mut self, slots: &[usize], obs: &[&Observation]) -> Result<Vec<[f64; 7]>> {
        self.plan_pending(slots)?;

        // 1. Reach tests (with g(s) where the rule needs it).
        let want: Vec<usize> = (0..slots.len()).filter(|&i| tracker(self, slots[i]).wants_encoding()).collect();
        let g = if want.is_empty() { vec![] } else { self.encode(&want.iter().map(|&i| obs[i]).collect::<Vec<_>>())? };
        let mut reached = Vec::new();
        for (i, &s) in slots.iter().enumerate() {
            let gi = want.iter().position(|&w| w == i).map(|k| g[k].as_slice());
            let first = tracker(self, s).step() == 0;
            let hit = tracker(self, s).observe(gi);
            let again = match self.mode {
                PlanMode::Replan => match self.replan_on {
                    ReplanOn::Reached => hit,
                    // Only the reach-testing rules drop a target at a tested step.
                    ReplanOn::Timeout => gi.is_some() && tracker(self, s).timed_out(),
                },
                // Every refresh re-plans, except the first step's (planned from s_0 just now).
                PlanMode::Receding => gi.is_some() && !first && tracker(self, s).refreshing(),
                _ => false,
            };
            if again {
                reached.push((i, gi.expect("a re-plan starts from a tested g(s)").to_vec()));
            }
        }

        // 2. DTAMP + Replanning: the rest of the milestones from g(s) to g_goal (receding horizon:
        // a whole fresh plan).
        if !reached.is_empty() {
            let t0 = Instant::now();
            let g0: Vec<Vec<f32>> = reached.iter().map(|(_, g)| g.clone()).collect();
            let p0 = self.plan_rows(&reached.iter().map(|&(i, _)| obs[i]).collect::<Vec<_>>(), &g0)?;
            let pg: Vec<Vec<f32>> =
                reached.iter().map(|&(i, _)| self.slots[slots[i]].as_ref().expect("slot").p_goal.clone()).collect();
            let planned: Vec<usize> = reached.iter().map(|&(i, _)| slots[i]).collect();
            let plans = self.plan(&planned, &p0, &pg)?;
            let share = t0.elapsed().as_secs_f64() / reached.len() as f64;
            for ((i, _), plan) in reached.iter().zip(plans) {
                let receding = self.mode == PlanMode::Receding;
                let t = tracker(self, slots[*i]);
                if receding {
                    t.restart(plan);
                } else {
                    t.replan(plan);
                }
                let x = self.slots[slots[*i]].as_mut().expect("slot");
                x.trace.plan_s += share;
                x.trace.plans += 1;
            }
        }

        // 3. Skill refresh z = π_ψ(s, g^a_k) where due.
        let mut refresh = Vec::new();
        let mut targets = Vec::new();
        for (i, &s) in slots.iter().enumerate() {
            if let Some(t) = tracker(self, s).advance() {
                refresh.push(i);
                targets.push(t);
            }
        }
        if !refresh.is_empty() {
            let o = self.obs_tensor(&refresh.iter().map(|&i| obs[i]).collect::<Vec<_>>());
            let d = targets[0].len();
            let m = Tensor::from_data(TensorData::new(targets.concat(), [refresh.len(), d]), &self.policy.device);
            let z = rows(&to_vec(self.policy.dtamp.act(&o, m))?, refresh.len());
            for (&i, z) in refresh.iter().zip(z) {
                let x = self.slots[slots[i]].as_mut().expect("slot");
                x.z = z;
                x.hidden = None;
            }
        }

        // 4. The action of every slot: the skill decoder's, continuing each one's recurrent
        // state, or the actor's raw action.
        let Some(decoder) = &self.policy.skill_decoder else {
            let z: Vec<f32> = slots.iter().flat_map(|&s| self.slots[s].as_ref().expect("slot").z.clone()).collect();
            return Ok(actions_from(&z, slots.len()));
        };
        let (mut zs, mut states): (Vec<&[f32]>, Vec<&mut SkillState>) = (Vec::new(), Vec::new());
        let mut by_slot: Vec<Option<&mut Slot>> = self.slots.iter_mut().map(Option::as_mut).collect();
        for &s in slots {
            let Slot { z, hidden, .. } = by_slot[s].take().expect("slot");
            zs.push(z.as_slice());
            states.push(hidden);
        }
        let p = &self.policy;
        let input = DecoderInput::new(decoder, &p.nn, &p.state_norm, &p.device, obs);
        let action = self.action;
        self.rngs.noise(slots, |noise| decode_step(decoder, &p.nn, &input, &zs, &mut states, action, noise))
    }

    fn finish(&mut self, slot: usize) -> AgentTrace {
        match self.slots.get_mut(slot).and_then(Option::take) {
            Some(mut x) => {
                if let Some(t) = x.tracker.take() {
                    x.trace.switches = t.switches;
                }
                x.trace
            }
            None => AgentTrace::default(),
        }
    }
}
