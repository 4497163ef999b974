//! DTAMP: the unified objective over a batch and the agent-facing encode / plan / act API
//! (reference §1, §3).
//!
//! (Design notes: docs/design.md, "Module notes", `nn/dtamp.rs`.)

use crate::nn::config::{CandidateScore, NegativeMode, NnConfig, ObsMode, PlanSpace, PlannerConfig};
use crate::nn::diffusion::planner::Planner;
use crate::nn::grads::stop_gradient;
use crate::nn::models::actor::Actor;
use crate::nn::models::critic::Critic;
use crate::nn::models::decoder::ImageDecoder;
use crate::nn::models::mlp::l2_normalize;
use crate::nn::models::perception::Obs;
use crate::nn::rng::Noise;
use crate::nn::trainer::{LossValues, Trainer, finite_values};
use anyhow::{Result, anyhow, bail};
use burn::prelude::*;
use burn::tensor::activation::softplus;
use rand::Rng;
use rand::seq::SliceRandom;

#[derive(Module, Debug)]
pub struct Dtamp {
    pub actor: Actor,
    pub critic: Critic,
    /// rgb mode only.
    pub decoder: Option<ImageDecoder>,
    pub planner: Planner,
    #[module(skip)]
    cfg: NnConfig,
}

/// One DTAMP training batch.
#[derive(Debug, Clone)]
pub struct DtampBatch {
    /// (B, H, …) frames s_{t+kΔ}, augmented.
    pub obs: Obs,
    /// (B, H, 3, S, S) the same frames unaugmented (the reconstruction target); `None` uses `obs`.
    pub target: Option<Tensor<5>>,
    /// (B, H, act_dim) the skill a_k (or raw action) at each frame.
    pub actions: Tensor<3>,
    /// (B) Δ/Δ_max of each sequence; needed when the U-Net is Δ-conditioned.
    pub delta: Option<Tensor<1>>,
}

/// The loss terms of one batch (scalar tensors, still in the graph).
#[derive(Debug, Clone)]
pub struct DtampLosses {
    pub total: Tensor<1>,
    pub actor: Tensor<1>,
    pub bc: Tensor<1>,
    /// −λ̃ mean Q / sg(mean |Q|); `None` during the BC-only warm-up.
    pub q: Option<Tensor<1>>,
    pub critic: Tensor<1>,
    pub diffusion: Tensor<1>,
    /// `None` in state mode.
    pub decoder: Option<Tensor<1>>,
}

impl DtampLosses {
    /// Named terms, for logging and the finiteness check.
    pub fn terms(&self) -> Vec<(&'static str, Tensor<1>)> {
        let mut v = vec![("actor", self.actor.clone()), ("bc", self.bc.clone())];
        if let Some(q) = &self.q {
            v.push(("q", q.clone()));
        }
        v.push(("critic", self.critic.clone()));
        v.push(("diffusion", self.diffusion.clone()));
        if let Some(d) = &self.decoder {
            v.push(("decoder", d.clone()));
        }
        v.push(("total", self.total.clone()));
        v
    }
}

impl Dtamp {
    pub fn new(cfg: &NnConfig, device: &Device) -> Dtamp {
        Dtamp {
            actor: Actor::new(cfg, device),
            critic: Critic::new(cfg, device),
            decoder: (cfg.obs == ObsMode::Rgb).then(|| ImageDecoder::new(cfg, device)),
            planner: Planner::from_config(cfg, device),
            cfg: cfg.clone(),
        }
    }

    pub fn config(&self) -> &NnConfig {
        &self.cfg
    }

    /// Milestone vectors g = [g^a ; g^c] (B, T, D) of observations (B, T, …).
    pub fn encode(&self, obs: &Obs) -> Tensor<3> {
        let ga = self.actor.encode(self.actor.embed(obs));
        let gc = self.critic.encode(self.critic.embed(obs));
        Tensor::cat(vec![ga, gc], 2)
    }

    /// The planner's rows (B, T, C) for observations (B, T, …): their codes g, or with
    /// `diffusion.space = "state"` the normalised states as they are.
    pub fn plan_rows(&self, obs: &Obs) -> Tensor<3> {
        match (self.cfg.diffusion.space, obs) {
            (PlanSpace::State, Obs::State(x)) => x.clone(),
            _ => self.encode(obs),
        }
    }

    /// The actor's output z = π(s, g^a) for frames (B, 1, …) and target milestones (B, D).
    pub fn act(&self, obs: &Obs, milestone: Tensor<2>) -> Tensor<2> {
        let d = self.cfg.half_dim();
        let goal = milestone.narrow(1, 0, d).unsqueeze_dim(1);
        self.actor.forward(self.actor.embed(obs), goal).squeeze_dim(1)
    }

    /// One control step's network work: g(s) (B, D) for the milestone-distance test and
    /// z = π(s, g^a) (B, act_dim), sharing the actor's perception pass.
    pub fn control(&self, obs: &Obs, milestone: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let d = self.cfg.half_dim();
        let ea = self.actor.embed(obs);
        let ga = self.actor.encode(ea.clone());
        let gc = self.critic.encode(self.critic.embed(obs));
        let z = self.actor.forward(ea, milestone.narrow(1, 0, d).unsqueeze_dim(1));
        (Tensor::cat(vec![ga, gc], 2).squeeze_dim(1), z.squeeze_dim(1))
    }

    /// Milestones g_1..g_{H−1} (B, H−1, D) from the planning-space start to goal (each (B, C): the
    /// codes g_0, g_goal, or with `diffusion.space = "state"` the normalised states); the last row is
    /// g_goal. Each half of a planned code is L2-renormalised; a planned state is encoded by the goal
    /// encoders. Use a `valid()` model for speed.
    /// With `opts.candidates` > 1 (state space only) that many plans are sampled one after another
    /// and each pair keeps the best by `opts.candidate_score` ([`Dtamp::sample_plan`]).
    pub fn plan(&self, x0: Tensor<2>, x_goal: Tensor<2>, opts: &PlannerConfig, noise: &mut Noise) -> Result<Tensor<3>> {
        Ok(self.milestones_of(self.sample_plan(x0, x_goal, opts, noise, None)?))
    }

    /// The planner's sampled rows (B, H, C) in planning space, row 0 the start (codes, or with
    /// `diffusion.space = "state"` normalised states), before [`Dtamp::milestones_of`] turns them
    /// into milestones. With `opts.candidates` > 1 the candidates are scored against `support`
    /// (normalised training states (N, C)) when `opts.candidate_score` is "support"
    /// ([`plan_support`]), else by [`Dtamp::plan_feasibility`].
    pub fn sample_plan(
        &self,
        x0: Tensor<2>,
        x_goal: Tensor<2>,
        opts: &PlannerConfig,
        noise: &mut Noise,
        support: Option<&Tensor<2>>,
    ) -> Result<Tensor<3>> {
        Ok(if opts.candidates > 1 {
            if self.cfg.diffusion.space != PlanSpace::State {
                bail!(
                    "planner.candidates = {} needs diffusion.space = \"state\" (candidates are scored as planned states)",
                    opts.candidates
                );
            }
            let plans = (0..opts.candidates)
                .map(|_| self.planner.sample(x0.clone(), x_goal.clone(), opts, noise))
                .collect::<Result<Vec<_>>>()?;
            let score = |p: &Tensor<3>| match (opts.candidate_score, support) {
                (CandidateScore::Critic, _) => Ok(self.plan_feasibility(p.clone())),
                (CandidateScore::Support, Some(bank)) => Ok(plan_support(p.clone(), bank)),
                (CandidateScore::Support, None) => {
                    Err(anyhow!("planner.candidate_score = \"support\" needs the training states to score against"))
                }
            };
            let scores = Tensor::stack::<2>(plans.iter().map(score).collect::<Result<Vec<_>>>()?, 1);
            best_rows(plans, scores.argmax(1).squeeze_dim::<1>(1))
        } else {
            self.planner.sample(x0, x_goal, opts, noise)?
        })
    }

    /// Milestones g_1..g_{H−1} (B, H−1, D) of sampled planning-space rows `x` (B, H, C): each half of
    /// a planned code L2-renormalised, or each planned state encoded by the goal encoders.
    pub fn milestones_of(&self, x: Tensor<3>) -> Tensor<3> {
        let [_, h, _] = x.dims();
        let rows = x.narrow(1, 1, h - 1);
        match self.cfg.diffusion.space {
            PlanSpace::Code => normalize_halves(rows, self.cfg.half_dim()),
            PlanSpace::State => self.encode(&Obs::State(rows)),
        }
    }

    /// How reachable the critic finds a planned sequence of normalised states (B, H, C), row 0 the
    /// start: for every interval k → k+1 the ensemble's minimum logit D(s_k, π(s_k, g^a_{k+1}),
    /// g^c_{k+1}) that the actor's skill from s_k leads to s_{k+1}; the weakest interval's (B).
    pub fn plan_feasibility(&self, states: Tensor<3>) -> Tensor<1> {
        let [_, h, _] = states.dims();
        let obs = Obs::State(states);
        let (ea, ec) = (self.actor.embed(&obs), self.critic.embed(&obs));
        let (ga, gc) = (self.actor.encode(ea.clone()), self.critic.encode(ec.clone()));
        let k = h - 1;
        let z = self.actor.forward(ea.narrow(1, 0, k), ga.narrow(1, 1, k));
        let q = self.critic.min_q(ec.narrow(1, 0, k), z, gc.narrow(1, 1, k));
        q.min_dim(1).squeeze_dim::<1>(1)
    }

    /// Decoded images (N, 3, S, S) of milestones (N, D); `None` in state mode.
    pub fn decode(&self, g: Tensor<2>) -> Option<Tensor<4>> {
        self.decoder.as_ref().map(|d| d.forward(g))
    }

    /// The loss terms of one batch at update number `update` (for the BC-only warm-up).
    pub fn losses(&self, batch: &DtampBatch, update: usize, rng: &mut impl Rng) -> Result<DtampLosses> {
        let c = &self.cfg;
        let [b, h] = batch.obs.batch_time();
        if h != c.diffusion.horizon {
            bail!("DTAMP batch has {h} frames per sequence; diffusion.horizon = {}", c.diffusion.horizon);
        }
        if b < 2 {
            bail!("DTAMP batch needs ≥ 2 sequences (negatives come from other sequences), got {b}");
        }
        let [_, _, a] = batch.actions.dims();
        if a != c.actor.act_dim {
            bail!("DTAMP batch actions have {a} dims; actor.act_dim = {}", c.actor.act_dim);
        }
        let k = h - 1;
        let emb_a = self.actor.embed(&batch.obs);
        let emb_c = self.critic.embed(&batch.obs);
        let ga = self.actor.encode(emb_a.clone());
        let gc = self.critic.encode(emb_c.clone());
        // The goal codes the imitation and diffusion losses see (detached for DTAMP−GCIL).
        let (goal_ga, goal_gc) =
            if c.dtamp.gcil { (ga.clone(), gc.clone()) } else { (ga.clone().detach(), gc.clone().detach()) };
        let s_a = emb_a.narrow(1, 0, k);
        let s_c = emb_c.narrow(1, 0, k);
        let act = batch.actions.clone().narrow(1, 0, k);
        let goal_a = goal_ga.clone().narrow(1, 1, k);
        let goal_c = goal_gc.clone().narrow(1, 1, k);

        let neg = negatives(&goal_gc, c.dtamp.negatives, rng).narrow(1, 1, k);
        let q_pos = self.critic.forward(s_c.clone(), act.clone(), goal_c.clone());
        let q_neg = self.critic.forward(s_c.clone(), act.clone(), neg);
        let critic = softplus(q_pos.neg(), 1.0).mean() + softplus(q_neg, 1.0).mean();

        let pi = self.actor.forward(s_a, goal_a);
        let bc = (pi.clone() - act).powi_scalar(2).mean();
        let q = (update >= c.dtamp.warmup_updates).then(|| {
            let frozen = stop_gradient(&self.critic);
            let qv = frozen.min_q(s_c.detach(), pi, goal_c.detach());
            let scale = qv.clone().abs().mean().detach().clamp_min(1e-8);
            (qv.mean() / scale).mul_scalar(-c.dtamp.rl_coeff)
        });
        let actor = match &q {
            Some(q) => bc.clone() + q.clone(),
            None => bc.clone(),
        };

        // Unpadded sequences use all H − 1 intervals: a length-conditioned ε_θ sees k/(H−1) = 1.
        let cond = match &batch.delta {
            Some(d) if self.planner.is_length_conditioned() => Some(d.ones_like()),
            d => d.clone(),
        };
        // In state space the planner learns the sequence's normalised states (no gradient to the encoders).
        let rows = match (c.diffusion.space, &batch.obs) {
            (PlanSpace::State, Obs::State(x)) => x.clone(),
            _ => Tensor::cat(vec![goal_ga, goal_gc], 2),
        };
        let diffusion = self.planner.loss(rows, cond, rng)?;
        let g = Tensor::cat(vec![ga, gc], 2);

        let decoder = match (&self.decoder, &batch.obs) {
            (Some(dec), Obs::Rgb(obs)) => {
                let target = batch.target.clone().unwrap_or_else(|| obs.clone());
                let [_, _, ch, sh, sw] = target.dims();
                let rec = dec.forward(g.reshape([b * h, c.goal_dim]));
                Some((rec - target.reshape([b * h, ch, sh, sw])).powi_scalar(2).mean())
            }
            _ => None,
        };

        let mut total = actor.clone() + critic.clone() + diffusion.clone().mul_scalar(c.dtamp.diffusion_coeff);
        if let Some(d) = &decoder {
            total = total + d.clone().mul_scalar(c.dtamp.decoder_coeff);
        }
        Ok(DtampLosses { total, actor, bc, q, critic, diffusion, decoder })
    }
}

impl Dtamp {
    /// The goal-conditioned behaviour-cloning loss (the GCBC baseline): mean (π(s_k, g^a_j) − a_k)²
    /// over frames k = 0..H−2 of each sequence, each with a hindsight goal j drawn uniformly from
    /// the later frames k+1..H−1 of the same sequence (so goals lie 8 to (H−1)·Δ_max steps ahead).
    /// Only the actor side (its perception, encoder and head) is trained.
    pub fn gcbc_loss(&self, batch: &DtampBatch, rng: &mut impl Rng) -> Result<Tensor<1>> {
        let [b, h] = batch.obs.batch_time();
        if h < 2 {
            bail!("GCBC batch has {h} frames per sequence; it needs ≥ 2 (a frame and a later goal)");
        }
        let [_, _, a] = batch.actions.dims();
        if a != self.cfg.actor.act_dim {
            bail!("GCBC batch actions have {a} dims; actor.act_dim = {}", self.cfg.actor.act_dim);
        }
        let k = h - 1;
        let emb = self.actor.embed(&batch.obs);
        let ga = self.actor.encode(emb.clone());
        let [_, _, d] = ga.dims();
        let mut idx = Vec::with_capacity(b * k);
        for i in 0..b {
            for t in 0..k {
                idx.push((i * h + rng.random_range(t + 1..h)) as i64);
            }
        }
        let idx = Tensor::<1, Int>::from_data(TensorData::new(idx, [b * k]), &ga.device());
        let goals = ga.reshape([b * h, d]).select(0, idx).reshape([b, k, d]);
        let pi = self.actor.forward(emb.narrow(1, 0, k), goals);
        Ok((pi - batch.actions.clone().narrow(1, 0, k)).powi_scalar(2).mean())
    }
}

/// Row b of `plans[best[b]]` for every row b: each pair's chosen candidate (B, H, C).
fn best_rows(plans: Vec<Tensor<3>>, best: Tensor<1, Int>) -> Tensor<3> {
    let ([b, h, c], n) = (plans[0].dims(), plans.len());
    // Candidate-major stacking: candidate j's row i sits at j·B + i.
    let rows = Tensor::cat(plans, 0).reshape([n * b, h * c]);
    let offsets = Tensor::<1, Int>::arange(0..b as i64, &rows.device());
    let idx = best.mul_scalar(b as i64) + offsets;
    rows.select(0, idx).reshape([b, h, c])
}

/// Rows 1 … h−1 (B, h−1, D) of the straight line from g_0 to g_goal (each (B, D)) in h points,
/// each half renormalised: the last row is g_goal. The planner's control (agent and probe).
pub fn straight_line(g0: Tensor<2>, g_goal: Tensor<2>, h: usize, half_dim: usize) -> Tensor<3> {
    let device = g0.device();
    let u: Vec<f32> = (1..h).map(|k| k as f32 / (h - 1) as f32).collect();
    let u = Tensor::<3>::from_data(TensorData::new(u, [1, h - 1, 1]), &device);
    let (a, b) = (g0.unsqueeze_dim::<3>(1), g_goal.unsqueeze_dim::<3>(1));
    normalize_halves(a.clone() + (b - a) * u, half_dim)
}

/// Each d-sized half of the last dimension L2-normalised.
pub fn normalize_halves(x: Tensor<3>, d: usize) -> Tensor<3> {
    let a = l2_normalize(x.clone().narrow(2, 0, d));
    let c = l2_normalize(x.narrow(2, d, d));
    Tensor::cat(vec![a, c], 2)
}

/// Negative critic codes g⁻ (B, H, d) for the codes g^c (B, H, d).
pub fn negatives(gc: &Tensor<3>, mode: NegativeMode, rng: &mut impl Rng) -> Tensor<3> {
    let [b, h, d] = gc.dims();
    let device = gc.device();
    match mode {
        NegativeMode::Nearest => {
            let flat = gc.clone().reshape([b * h, d]);
            let x = flat.clone().detach();
            let sq = x.clone().powi_scalar(2).sum_dim(1);
            let dist = sq.clone() + sq.transpose() - x.clone().matmul(x.transpose()).mul_scalar(2.0);
            let same: Vec<f32> =
                (0..b * h).flat_map(|i| (0..b * h).map(move |j| if i / h == j / h { 1e9 } else { 0.0 })).collect();
            let dist = dist + Tensor::from_data(TensorData::new(same, [b * h, b * h]), &device);
            let idx = dist.argmin(1).reshape([b * h]);
            flat.select(0, idx).reshape([b, h, d])
        }
        NegativeMode::Shuffled => {
            let rolled: Vec<i64> = (0..b).map(|i| ((i + 1) % b) as i64).collect();
            let mut perm: Vec<i64> = (0..h as i64).collect();
            perm.shuffle(rng);
            let rolled = Tensor::<1, Int>::from_data(TensorData::new(rolled, [b]), &device);
            let perm = Tensor::<1, Int>::from_data(TensorData::new(perm, [h]), &device);
            gc.clone().select(0, rolled).select(1, perm)
        }
    }
}

/// The DTAMP trainer: one Adam over all parameters with `dtamp.lr`, `dtamp.adam_eps`, `dtamp.grad_clip`.
pub fn dtamp_trainer(model: Dtamp) -> Trainer<Dtamp> {
    let t = &model.config().dtamp;
    let (lr, eps, clip) = (t.lr, t.adam_eps, t.grad_clip);
    Trainer::new(model, lr, eps, clip)
}

impl Trainer<Dtamp> {
    /// One DTAMP update on `batch`; errors (before touching the weights) if a loss is not finite.
    pub fn step(&mut self, batch: &DtampBatch, rng: &mut impl Rng) -> Result<LossValues> {
        let losses = self.model.losses(batch, self.updates, rng)?;
        let values = finite_values(&losses.terms())?;
        let planner_lr = self.model.config().dtamp.planner_lr;
        self.apply_groups(losses.total, |m| &m.planner, planner_lr);
        Ok(values)
    }

    /// One GCBC update (the behaviour-cloning baseline) on `batch`.
    pub fn step_gcbc(&mut self, batch: &DtampBatch, rng: &mut impl Rng) -> Result<LossValues> {
        let bc = self.model.gcbc_loss(batch, rng)?;
        let values = finite_values(&[("bc", bc.clone()), ("total", bc.clone())])?;
        self.apply(bc);
        Ok(values)
    }
}

/// Each row of `m` (M, D) replaced by its nearest row of `bank` (N, D) in squared L2.
pub fn snap_to_bank(m: Tensor<2>, bank: &Tensor<2>) -> Tensor<2> {
    let (_, idx) = nearest_in_bank(m, bank);
    bank.clone().select(0, idx)
}

/// For each row of `m` (M, D) its squared L2 distance to the nearest row of `bank` (N, D) and that
/// row's index, each (M). `bank` is searched in chunks of rows, so no (M, N) matrix larger than
/// `M × 8192` is made.
pub fn nearest_in_bank(m: Tensor<2>, bank: &Tensor<2>) -> (Tensor<1>, Tensor<1, Int>) {
    let [n, _] = bank.dims();
    let m2 = m.clone().powi_scalar(2).sum_dim(1);
    let (mut best_d, mut best_i): (Option<Tensor<2>>, Option<Tensor<2, Int>>) = (None, None);
    const CHUNK: usize = 8192;
    for start in (0..n).step_by(CHUNK) {
        let b = bank.clone().narrow(0, start, CHUNK.min(n - start));
        let b2 = b.clone().powi_scalar(2).sum_dim(1).transpose();
        let d = m2.clone() + b2 - m.clone().matmul(b.transpose()).mul_scalar(2.0);
        let (dmin, imin) = d.min_dim_with_indices(1);
        let imin = imin.add_scalar(start as i64);
        (best_d, best_i) = match (best_d, best_i) {
            (Some(bd), Some(bi)) => {
                let better = dmin.clone().lower(bd.clone());
                (Some(bd.mask_where(better.clone(), dmin)), Some(bi.mask_where(better, imin)))
            }
            _ => (Some(dmin), Some(imin)),
        };
    }
    let d = best_d.expect("a non-empty bank").squeeze_dim::<1>(1).clamp_min(0.0);
    (d, best_i.expect("a non-empty bank").squeeze_dim::<1>(1))
}

/// How far a planned state sequence (B, H, C) strays from the play data `bank` (N, C): minus the
/// squared distance of its least supported row 1 … H−1 to the nearest bank row (B); higher is better.
pub fn plan_support(states: Tensor<3>, bank: &Tensor<2>) -> Tensor<1> {
    let [b, h, c] = states.dims();
    let (d, _) = nearest_in_bank(states.narrow(1, 1, h - 1).reshape([b * (h - 1), c]), bank);
    d.reshape([b, h - 1]).max_dim(1).squeeze_dim::<1>(1).neg()
}

#[cfg(test)]
mod straight_tests {
    use super::{snap_to_bank, straight_line};
    use burn::prelude::*;

    #[test]
    fn snapping_picks_the_nearest_bank_row_across_chunks() {
        let dev = Device::default();
        // 10 000 bank rows (two chunks), all far but row 3 (2, 0), row 9 000 (10, 0) and row 9 001
        // (10, 1): the nearest of (2.4, 0.5) is row 3 (first chunk), of (9.8, 0.1) row 9 000 (second).
        let mut bank: Vec<f32> = (0..10_000).flat_map(|i| [100.0 + i as f32, 100.0]).collect();
        bank[6..8].copy_from_slice(&[2.0, 0.0]);
        bank[18_000..18_004].copy_from_slice(&[10.0, 0.0, 10.0, 1.0]);
        let bank = Tensor::<2>::from_data(TensorData::new(bank, [10_000, 2]), &dev);
        let m = Tensor::<2>::from_data(TensorData::new(vec![2.4f32, 0.5, 9.8, 0.1], [2, 2]), &dev);
        let s: Vec<f32> = snap_to_bank(m, &bank).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(s, vec![2.0, 0.0, 10.0, 0.0]);
    }

    #[test]
    fn the_straight_line_plan_ends_at_the_goal_with_unit_halves() {
        let dev = Device::default();
        let a = Tensor::<2>::from_data(TensorData::new(vec![1f32, 0.0, 0.0, 1.0], [1, 4]), &dev);
        let b = Tensor::<2>::from_data(TensorData::new(vec![0f32, 1.0, 1.0, 0.0], [1, 4]), &dev);
        let plan: Vec<f32> = straight_line(a, b, 5, 2).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(plan.len(), 4 * 4);
        let rows: Vec<&[f32]> = plan.chunks(4).collect();
        assert!(rows[3].iter().zip([0.0, 1.0, 1.0, 0.0]).all(|(x, y)| (x - y).abs() < 1e-6), "{:?}", rows[3]);
        for row in &rows {
            for half in row.chunks(2) {
                assert!((half.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-5, "{row:?}");
            }
        }
        // Halfway, each half points midway between its endpoints.
        assert!((rows[1][0] - rows[1][1]).abs() < 1e-6 && rows[1][0] > 0.7, "{:?}", rows[1]);
    }
}
