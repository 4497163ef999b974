//! The DTAMP agent (reference §1.2 and §5): plan milestones g_1 … g_goal once from (s_0, s_goal)
//! by latent diffusion, then at every step
//! 1. test whether a milestone is reached (δ) or the target timed out (τ_lim) — [`MilestoneTracker`];
//! 2. when the skill is due (every `skill_duration` steps or after a target change), ask the actor
//!    for a skill z = π_ψ(s, g^a_k);
//! 3. the frozen Play-LMP skill decoder turns (frames since the skill started, z) into a 7-d action.
//!
//! [`PlanMode`]: plan once, re-plan the rest from g(s) to g_goal whenever a milestone is reached
//! (DTAMP + Replanning), or no planner at all (the only milestone is g_goal).
//! All network calls are batched over the active rollouts.

use super::milestones::{MilestoneTracker, TrackerParams, subsample};
use super::{Agent, AgentTrace, Episode, Observation};
use crate::data::augment::normalize_chw;
use crate::data::sampler::STATE_DIM;
use crate::nn::config::{NnConfig, ObsMode, PlannerConfig};
use crate::nn::dtamp::Dtamp;
use crate::nn::lmp::{DecoderState, SkillDecoder};
use crate::nn::perception::{MinMaxNormalizer, Obs};
use anyhow::{Result, anyhow};
use burn::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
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
}

/// The trained networks the agent needs (inference copies, no autodiff).
pub struct DtampPolicy {
    pub nn: NnConfig,
    pub dtamp: Dtamp,
    pub skill_decoder: SkillDecoder,
    /// State mode's input scaling (the training frames' min–max).
    pub state_norm: MinMaxNormalizer,
    pub device: Device,
}

struct Slot {
    start: Observation,
    goal: Observation,
    /// g_goal, kept for re-planning.
    g_goal: Vec<f32>,
    tracker: Option<MilestoneTracker>,
    /// The current skill z.
    z: Vec<f32>,
    /// The skill decoder's recurrent state, one (hidden) row per layer; `None` right after a refresh.
    hidden: Option<Vec<Vec<f32>>>,
    trace: AgentTrace,
}

pub struct DtampAgent {
    policy: DtampPolicy,
    planner: PlannerConfig,
    params: TrackerParams,
    mode: PlanMode,
    slots: Vec<Option<Slot>>,
    rng: ChaCha8Rng,
    name: String,
}

fn to_vec(t: Tensor<2>) -> Result<Vec<f32>> {
    t.try_into_vec_as::<f32>().map_err(|e| anyhow!("reading a network output: {e:?}"))
}

fn rows(v: &[f32], n: usize) -> Vec<Vec<f32>> {
    let d = v.len() / n.max(1);
    v.chunks(d.max(1)).map(|c| c.to_vec()).collect()
}

impl DtampAgent {
    pub fn new(policy: DtampPolicy, planner: PlannerConfig, params: TrackerParams, mode: PlanMode, seed: u64) -> Self {
        let name = match mode {
            PlanMode::Once => "DTAMP",
            PlanMode::Replan => "DTAMP + Replanning",
            PlanMode::None => "DTAMP without planner",
        }
        .to_string();
        DtampAgent {
            policy,
            planner,
            params,
            mode,
            slots: Vec::new(),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xD7A3),
            name,
        }
    }

    pub fn policy(&self) -> &DtampPolicy {
        &self.policy
    }

    /// A (B, 1, …) observation tensor.
    fn obs_tensor(&self, obs: &[&Observation]) -> Obs {
        let (nn, dev) = (&self.policy.nn, &self.policy.device);
        let b = obs.len();
        match nn.obs {
            ObsMode::Rgb => {
                let s = nn.image_size;
                let n = 3 * s * s;
                let mut v = vec![0.0; b * n];
                for (o, out) in obs.iter().zip(v.chunks_mut(n)) {
                    normalize_chw(&o.image, s, out);
                }
                Obs::Rgb(Tensor::from_data(TensorData::new(v, [b, 1, 3, s, s]), dev))
            }
            ObsMode::State => {
                let mut v = vec![0.0; b * STATE_DIM];
                for (o, out) in obs.iter().zip(v.chunks_mut(STATE_DIM)) {
                    self.policy.state_norm.apply_into(&o.state, out);
                }
                Obs::State(Tensor::from_data(TensorData::new(v, [b, 1, STATE_DIM]), dev))
            }
        }
    }

    /// g(s) rows for observations.
    fn encode(&self, obs: &[&Observation]) -> Result<Vec<Vec<f32>>> {
        let t = self.obs_tensor(obs);
        to_vec(self.policy.dtamp.encode(&t).squeeze_dim::<2>(1)).map(|v| rows(&v, obs.len()))
    }

    /// Plans (B, H−1) milestones between each (g_0, g_goal) pair.
    fn plan(&mut self, g0: &[Vec<f32>], goal: &[Vec<f32>]) -> Result<Vec<Vec<Vec<f32>>>> {
        let (b, d) = (g0.len(), g0[0].len());
        let dev = &self.policy.device;
        let t = |v: &[Vec<f32>]| Tensor::<2>::from_data(TensorData::new(v.concat(), [b, d]), dev);
        let plan = self.policy.dtamp.plan(t(g0), t(goal), &self.planner, &mut self.rng)?;
        let [_, h, _] = plan.dims();
        let v = plan.try_into_vec_as::<f32>().map_err(|e| anyhow!("reading the plan: {e:?}"))?;
        Ok(v.chunks(h * d).map(|p| rows(p, h)).collect())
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
        let g0 = self.encode(&starts.iter().collect::<Vec<_>>())?;
        let gg = self.encode(&goals.iter().collect::<Vec<_>>())?;
        let plans = match self.mode {
            PlanMode::None => gg.iter().map(|g| vec![g.clone()]).collect(),
            PlanMode::Once | PlanMode::Replan => self.plan(&g0, &gg)?,
        };
        let share = t0.elapsed().as_secs_f64() / pending.len() as f64;
        for ((&s, plan), g_goal) in pending.iter().zip(plans).zip(gg) {
            let x = self.slots[s].as_mut().expect("active slot");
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

    fn needs_images(&self) -> bool {
        self.policy.nn.obs == ObsMode::Rgb
    }

    fn begin(&mut self, slot: usize, _episode: Episode, start: &Observation, goal: &Observation) -> Result<()> {
        if self.slots.len() <= slot {
            self.slots.resize_with(slot + 1, || None);
        }
        self.slots[slot] = Some(Slot {
            start: start.clone(),
            goal: goal.clone(),
            g_goal: Vec::new(),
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
            if tracker(self, s).observe(gi) && self.mode == PlanMode::Replan {
                reached.push((i, gi.expect("a reach was tested on g(s)").to_vec()));
            }
        }

        // 2. DTAMP + Replanning: the rest of the milestones from g(s) to g_goal.
        if !reached.is_empty() {
            let t0 = Instant::now();
            let g0: Vec<Vec<f32>> = reached.iter().map(|(_, g)| g.clone()).collect();
            let gg: Vec<Vec<f32>> =
                reached.iter().map(|&(i, _)| self.slots[slots[i]].as_ref().expect("slot").g_goal.clone()).collect();
            let plans = self.plan(&g0, &gg)?;
            let share = t0.elapsed().as_secs_f64() / reached.len() as f64;
            for ((i, _), plan) in reached.iter().zip(plans) {
                let t = tracker(self, slots[*i]);
                let n = t.replan_len();
                t.replan(subsample(&plan, n));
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

        // 4. The skill decoder's action for every slot, continuing each one's recurrent state.
        let b = slots.len();
        let frames = self.obs_tensor(obs);
        let dev = self.policy.device.clone();
        let zdim = self.slots[slots[0]].as_ref().expect("slot").z.len();
        let z: Vec<f32> = slots.iter().flat_map(|&s| self.slots[s].as_ref().expect("slot").z.clone()).collect();
        let z = Tensor::from_data(TensorData::new(z, [b, zdim]), &dev);
        let (layers, hsize) = (self.policy.nn.lmp.decoder_layers, self.policy.nn.lmp.decoder_hidden);
        let hidden: Vec<Tensor<2>> = (0..layers)
            .map(|l| {
                let mut v = Vec::with_capacity(b * hsize);
                for &s in slots {
                    match &self.slots[s].as_ref().expect("slot").hidden {
                        Some(h) => v.extend_from_slice(&h[l]),
                        None => v.resize(v.len() + hsize, 0.0),
                    }
                }
                Tensor::from_data(TensorData::new(v, [b, hsize]), &dev)
            })
            .collect();
        let (actions, state) = self.policy.skill_decoder.step(&frames, z, Some(&DecoderState { hidden }));
        let actions = to_vec(actions)?;
        let state: Vec<Vec<f32>> = state.hidden.into_iter().map(to_vec).collect::<Result<_>>()?;
        for (i, &s) in slots.iter().enumerate() {
            let x = self.slots[s].as_mut().expect("slot");
            x.hidden = Some(state.iter().map(|h| h[i * hsize..(i + 1) * hsize].to_vec()).collect());
        }
        let a = actions.len() / b;
        Ok(actions.chunks(a).map(|c| std::array::from_fn(|k| c.get(k).copied().unwrap_or(0.0) as f64)).collect())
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
