//! The latent diffusion milestone planner (reference §2.7, paper §3.3–3.4): ε_θ (the temporal
//! U-Net) plus the noise schedule, conditioned on g_0 and g_goal by inpainting rows 0 and H−1.
//!
//! (Design notes: docs/design.md, "Module notes", `nn/diffusion/planner.rs`.)

use crate::nn::config::{NnConfig, PlanCondition, PlannerConfig, Prediction, UnetConfig};
use crate::nn::diffusion::unet::{DeltaCondition, TemporalUnet};
use crate::nn::diffusion::{Inpaint, NoiseSchedule, sample, scheduler_for};
use crate::nn::models::mlp::Mlp;
use crate::nn::rng::{Noise, bernoulli_column, gaussian_like};
use anyhow::{Result, bail};
use burn::prelude::*;
use rand::Rng;

#[derive(Module, Debug)]
pub struct Planner {
    pub unet: TemporalUnet,
    #[module(skip)]
    schedule: NoiseSchedule,
    horizon: usize,
    condition_dropout: f64,
    /// The diffusion runs on s·g (`diffusion.latent_scale`; 1 = the reference).
    latent_scale: f64,
    /// The network's output: ε̂ (the reference) or x̂_0 (`diffusion.prediction`).
    #[module(skip)]
    prediction: Prediction,
    /// How ε_θ sees g_0 and g_goal (`diffusion.condition`).
    #[module(skip)]
    condition: PlanCondition,
    /// `diffusion.length_condition`: logits of k ∈ 1 … H−1 (the intervals until the goal row)
    /// from s·g_0 ‖ s·g_goal; ε_θ is then conditioned on k/(H−1) in place of Δ/Δ_max.
    length_head: Option<Mlp>,
    /// `diffusion.paced_line`: the residual's line reaches g_goal at the plan's length k.
    #[module(skip)]
    paced: bool,
    /// `diffusion.loss_weights` as one weight per dimension (C); `None`: all 1.
    #[module(skip)]
    dim_weights: Option<Vec<f32>>,
}

impl Planner {
    /// A planner over sequences of `horizon` latents of size `transition_dim`, with N = `steps`,
    /// conditioned by inpainting (the reference).
    pub fn new(
        unet: &UnetConfig,
        transition_dim: usize,
        horizon: usize,
        steps: usize,
        cosine_s: f64,
        device: &Device,
    ) -> Planner {
        Planner::conditioned(unet, transition_dim, horizon, steps, cosine_s, PlanCondition::Inpaint, device)
    }

    /// [`Planner::new`] with ε_θ seeing g_0 and g_goal as `condition` says.
    pub fn conditioned(
        unet: &UnetConfig,
        transition_dim: usize,
        horizon: usize,
        steps: usize,
        cosine_s: f64,
        condition: PlanCondition,
        device: &Device,
    ) -> Planner {
        let context = if condition.concatenates() { 2 * transition_dim } else { 0 };
        Planner {
            unet: TemporalUnet::with_context(unet, transition_dim, context, device),
            schedule: NoiseSchedule::cosine(steps, cosine_s),
            horizon,
            condition_dropout: unet.condition_dropout,
            latent_scale: 1.0,
            prediction: Prediction::Epsilon,
            condition,
            length_head: None,
            paced: false,
            dim_weights: None,
        }
    }

    /// Conditions ε_θ on the plan's length and adds the head that chooses it (`diffusion.length_condition`).
    pub fn with_length_head(mut self, transition_dim: usize, device: &Device) -> Planner {
        self.length_head = Some(Mlp::new(2 * transition_dim, &[256, 256], self.horizon - 1, true, device));
        self
    }

    /// Diffuses s·g instead of g (and returns samples divided by s): milestone halves are unit
    /// vectors, ≈ 1/√d per entry, so s = √d gives entries of unit scale, the data scale the cosine
    /// schedule was designed for.
    pub fn with_latent_scale(mut self, s: f64) -> Planner {
        self.latent_scale = s;
        self
    }

    /// Trains and samples with the network predicting `p` (ε by default).
    pub fn with_prediction(mut self, p: Prediction) -> Planner {
        self.prediction = p;
        self
    }

    /// The planner described by `nn`: over D-dimensional milestone codes, or over normalised states
    /// (`diffusion.space`).
    pub fn from_config(nn: &NnConfig, device: &Device) -> Planner {
        let d = &nn.diffusion;
        let p = Planner::conditioned(&nn.unet, nn.plan_dim(), d.horizon, d.steps, d.cosine_s, d.condition, device)
            .with_latent_scale(nn.plan_scale())
            .with_prediction(d.prediction);
        let p = if d.length_condition { p.with_length_head(nn.plan_dim(), device) } else { p };
        let p = if d.paced_line { p.with_paced_line() } else { p };
        p.with_loss_weights(nn.plan_dim(), &d.loss_weights)
    }

    /// Weights ranges [first, end) of the C dimensions in the diffusion loss (`diffusion.loss_weights`;
    /// none: all 1).
    pub fn with_loss_weights(mut self, c: usize, ranges: &[(usize, usize, f64)]) -> Planner {
        if ranges.is_empty() {
            return self;
        }
        let mut w = vec![1f32; c];
        for &(a, b, weight) in ranges {
            w[a.min(c)..b.min(c)].iter_mut().for_each(|x| *x = weight as f32);
        }
        self.dim_weights = Some(w);
        self
    }

    /// The residual's line reaches g_goal at each plan's length k (`diffusion.paced_line`; a
    /// length-conditioned residual planner only).
    pub fn with_paced_line(mut self) -> Planner {
        self.paced = true;
        self
    }

    /// The rows k of the goal per sequence from a length condition k/(H−1) (B), when the line is paced.
    fn paced_rows(&self, condition: Option<&Tensor<1>>) -> Result<Option<Vec<usize>>> {
        let (true, Some(c)) = (self.paced && self.length_head.is_some(), condition) else { return Ok(None) };
        let v = c.clone().try_into_vec_as::<f32>().map_err(|e| anyhow::anyhow!("the plan lengths: {e:?}"))?;
        Ok(Some(
            v.iter()
                .map(|&x| ((x as f64 * (self.horizon - 1) as f64).round() as usize).clamp(1, self.horizon - 1))
                .collect(),
        ))
    }

    /// Whether ε_θ's Δ input is the plan's length k/(H−1) (`diffusion.length_condition`).
    pub fn is_length_conditioned(&self) -> bool {
        self.length_head.is_some()
    }

    /// Logits (B, H−1) of the plan's length k = 1 … H−1 from g_0 and g_goal (B, C); `None` without a
    /// length head.
    fn length_logits(&self, g0: Tensor<2>, g_goal: Tensor<2>) -> Option<Tensor<2>> {
        let s = self.latent_scale;
        self.length_head.as_ref().map(|m| m.forward(Tensor::cat(vec![g0.mul_scalar(s), g_goal.mul_scalar(s)], 1)))
    }

    /// Cross-entropy of the length head on sequences (B, H, C) whose goal rows are `k` (each in
    /// 1 … H−1); `None` without a length head.
    pub fn length_loss(&self, g: Tensor<3>, k: &[usize]) -> Option<Tensor<1>> {
        let h = self.horizon;
        let logits = self.length_logits(row(&g, 0), row(&g, h - 1))?;
        let [b, classes] = logits.dims();
        let onehot: Vec<f32> =
            k.iter().flat_map(|&k| (1..=classes).map(move |j| if j == k { 1.0 } else { 0.0 })).collect();
        let onehot = Tensor::<2>::from_data(TensorData::new(onehot, [b, classes]), &logits.device());
        let logp = burn::tensor::activation::log_softmax(logits, 1);
        Some((logp * onehot).sum_dim(1).mean().neg())
    }

    /// The length head's k̂ ∈ 1 … H−1 per sequence: the most probable k, or with `quantile` q the
    /// smallest k whose cumulative probability reaches q (`planner.length_quantile`); `None` without
    /// a length head.
    pub fn planned_length(&self, g0: Tensor<2>, g_goal: Tensor<2>, quantile: Option<f64>) -> Option<Tensor<1>> {
        let logits = self.length_logits(g0, g_goal)?;
        Some(match quantile {
            None => logits.argmax(1).float().squeeze_dim(1).add_scalar(1.0),
            Some(q) => quantile_class(burn::tensor::activation::softmax(logits, 1), q),
        })
    }

    pub fn schedule(&self) -> &NoiseSchedule {
        &self.schedule
    }

    pub fn unet(&self) -> &TemporalUnet {
        &self.unet
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Diffusion loss on clean sequences g (B, H, C) with endpoints inpainted: mean squared error
    /// of ε̂ against ε (or of x̂_0 against g with `Prediction::X0`) over the free rows. `delta` (B)
    /// is Δ/Δ_max of each sequence; required iff the U-Net is Δ-conditioned.
    pub fn loss(&self, g: Tensor<3>, delta: Option<Tensor<1>>, rng: &mut impl Rng) -> Result<Tensor<1>> {
        let steps: Vec<usize> = (0..g.dims()[0]).map(|_| rng.random_range(0..self.schedule.len())).collect();
        self.loss_at(g, delta, &steps, rng)
    }

    /// [`Planner::loss`] at the given diffusion step of each sequence (B).
    pub fn loss_at(
        &self,
        g: Tensor<3>,
        delta: Option<Tensor<1>>,
        steps: &[usize],
        rng: &mut impl Rng,
    ) -> Result<Tensor<1>> {
        let [b, h, c] = g.dims();
        if h != self.horizon {
            bail!("diffusion loss: sequences have {h} rows but diffusion.horizon = {}", self.horizon);
        }
        if steps.len() != b || steps.iter().any(|&n| n >= self.schedule.len()) {
            bail!("diffusion loss: {} steps for {b} sequences, each below N = {}", steps.len(), self.schedule.len());
        }
        let device = g.device();
        let g = g.mul_scalar(self.latent_scale);
        let (g0, g1) = (row(&g, 0), row(&g, h - 1));
        let context = self.context(&g0, &g1);
        // What is diffused: g itself, or its deviation from the straight line g_0 → g_goal (at the
        // sequence's own pace with `diffusion.paced_line`).
        let paced = self.paced_rows(delta.as_ref())?;
        let g = match self.condition {
            PlanCondition::Residual => g - paced_line(&g0, &g1, h, paced.as_deref()),
            PlanCondition::Inpaint | PlanCondition::Concat => g,
        };
        let inpaint = endpoints_of(&g);
        let free = inpaint.free_mask(h, &device);
        let eps = gaussian_like([b, h, c], &device, rng) * free.clone();
        let x = inpaint.apply(self.schedule.q_sample(g.clone(), eps.clone(), steps));
        let cond = match (self.unet.is_delta_conditioned(), delta) {
            (true, Some(value)) => Some(DeltaCondition {
                value: value.unsqueeze_dim(1),
                keep: bernoulli_column(b, 1.0 - self.condition_dropout, &device, rng),
            }),
            (true, None) => bail!("diffusion loss: unet.delta_condition = true needs Δ/Δ_max for every sequence"),
            (false, _) => None,
        };
        let n = Tensor::<1>::from_data(TensorData::new(steps.iter().map(|&k| k as f32).collect(), [b]), &device);
        let out = self.unet.forward(with_context(x, context.as_ref()), n, cond.as_ref()) * free.clone();
        let target = match self.prediction {
            Prediction::Epsilon => eps,
            Prediction::X0 => g * free,
            Prediction::V => {
                let (a, s) = self.schedule.coefficients(steps, &device);
                eps * a - g * s * free
            }
        };
        let err = (out - target).powi_scalar(2);
        Ok(match &self.dim_weights {
            Some(w) => (err * Tensor::<3>::from_data(TensorData::new(w.clone(), [1, 1, c]), &device)).mean(),
            None => err.mean(),
        })
    }

    /// Samples (B, H, C) sequences with rows 0 and H−1 fixed to g_0 and g_goal (B, C).
    /// Call it on a `valid()` (no-autodiff) module for speed.
    pub fn sample(
        &self,
        g0: Tensor<2>,
        g_goal: Tensor<2>,
        opts: &PlannerConfig,
        noise: &mut Noise,
    ) -> Result<Tensor<3>> {
        // A length-conditioned planner plans as many intervals as its head expects.
        let length = self
            .planned_length(g0.clone(), g_goal.clone(), opts.length_quantile)
            .map(|k| k.div_scalar((self.horizon - 1) as f64));
        self.sample_at(g0, g_goal, length, opts, noise)
    }

    /// [`Planner::sample`] with an optional Δ/Δ_max per row (B) in place of `planner.delta_target`:
    /// with it, ε̂ is conditioned on each row's Δ (mixed with the unconditional ε̂ by β when
    /// `planner.guidance` is on, purely conditional otherwise).
    pub fn sample_at(
        &self,
        g0: Tensor<2>,
        g_goal: Tensor<2>,
        delta: Option<Tensor<1>>,
        opts: &PlannerConfig,
        noise: &mut Noise,
    ) -> Result<Tensor<3>> {
        let [b, c] = g0.dims();
        let device = g0.device();
        if (opts.guidance || delta.is_some()) && !self.unet.is_delta_conditioned() {
            bail!("planner.guidance and a planned Δ need a U-Net trained with unet.delta_condition = true");
        }
        if let Some(d) = &delta
            && d.dims()[0] != b
        {
            bail!("planner: {} Δ values for {b} sequences", d.dims()[0]);
        }
        let s = self.latent_scale;
        let scaled = PlannerConfig { clip_x0: opts.clip_x0 * s, ..opts.clone() };
        let scheduler = scheduler_for(&self.schedule, opts.sampler, &scaled);
        let (g0, g_goal) = (g0.mul_scalar(s), g_goal.mul_scalar(s));
        let context = self.context(&g0, &g_goal);
        let paced = self.paced_rows(delta.as_ref())?;
        let base = (self.condition == PlanCondition::Residual)
            .then(|| paced_line(&g0, &g_goal, self.horizon, paced.as_deref()));
        let inpaint = match &base {
            Some(_) => Inpaint::endpoints(g0.zeros_like(), g0.zeros_like(), self.horizon),
            None => Inpaint::endpoints(g0.clone(), g_goal.clone(), self.horizon),
        };
        // Purely conditional on the given Δ (no unconditional half to mix with).
        let given = match (&delta, opts.guidance) {
            (Some(d), false) => {
                Some(DeltaCondition { value: d.clone().unsqueeze_dim(1), keep: Tensor::ones([b, 1], &device) })
            }
            _ => None,
        };
        let target = |device: &Device| match &delta {
            Some(d) => d.clone().unsqueeze_dim(1),
            None => Tensor::full([b, 1], opts.delta_target as f32, device),
        };
        let guided = opts.guidance.then(|| {
            let keep: Vec<f32> = (0..2 * b).map(|i| if i < b { 0.0 } else { 1.0 }).collect();
            DeltaCondition {
                value: Tensor::cat(vec![target(&device), target(&device)], 0),
                keep: Tensor::from_data(TensorData::new(keep, [2 * b, 1]), &device),
            }
        });
        let beta = opts.guidance_beta;
        let doubled = context.as_ref().map(|c| Tensor::cat(vec![c.clone(), c.clone()], 0));
        let net = |x: Tensor<3>, n: usize| match &guided {
            None => self.unet.forward(
                with_context(x, context.as_ref()),
                Tensor::full([b], n as f32, &device),
                given.as_ref(),
            ),
            Some(cond) => {
                let both = self.unet.forward(
                    with_context(Tensor::cat(vec![x.clone(), x], 0), doubled.as_ref()),
                    Tensor::full([2 * b], n as f32, &device),
                    Some(cond),
                );
                let uncond = both.clone().narrow(0, 0, b);
                let conditioned = both.narrow(0, b, b);
                uncond.clone() + (conditioned - uncond).mul_scalar(beta)
            }
        };
        // An x̂_0 output becomes ε̂ = (x_n − √ᾱ_n x̂_0) / √(1 − ᾱ_n), which the schedulers consume.
        let eps_fn = |x: Tensor<3>, n: usize| match self.prediction {
            Prediction::Epsilon => net(x, n),
            Prediction::X0 => {
                let ab = self.schedule.alphas_cumprod[n];
                (x.clone() - net(x, n).mul_scalar(ab.sqrt())).mul_scalar(1.0 / (1.0 - ab).sqrt())
            }
            // ε̂ = √ᾱ_n v̂ + √(1 − ᾱ_n) x_n.
            Prediction::V => {
                let ab = self.schedule.alphas_cumprod[n];
                net(x.clone(), n).mul_scalar(ab.sqrt()) + x.mul_scalar((1.0 - ab).sqrt())
            }
        };
        let x = sample(scheduler.as_ref(), eps_fn, [b, self.horizon, c], &inpaint, &device, noise);
        // A paced plan holds g_goal exactly after its row k, as its training sequences do.
        let x = match &paced {
            Some(k) => x * before_rows(k, self.horizon, &device),
            None => x,
        };
        Ok(match base {
            // The line's last row is g_0 + (g_goal − g_0) · 1, not g_goal to the bit: set both again.
            Some(base) => Inpaint::endpoints(g0, g_goal, self.horizon).apply(x + base),
            None => x,
        }
        .div_scalar(s))
    }

    /// g_0 ‖ g_goal (B, 2C) repeated on every row (B, H, 2C) when ε_θ reads them as channels.
    fn context(&self, g0: &Tensor<2>, g_goal: &Tensor<2>) -> Option<Tensor<3>> {
        self.condition.concatenates().then(|| {
            let [b, c] = g0.dims();
            Tensor::cat(vec![g0.clone(), g_goal.clone()], 1).unsqueeze_dim::<3>(1).expand([b, self.horizon, 2 * c])
        })
    }
}

/// Row `k` (B, C) of sequences (B, H, C).
fn row(g: &Tensor<3>, k: usize) -> Tensor<2> {
    g.clone().narrow(1, k, 1).squeeze_dim(1)
}

/// The straight line from g_0 to g_goal (each (B, C)) in `h` rows (B, h, C), not renormalised.
fn line(g0: &Tensor<2>, g_goal: &Tensor<2>, h: usize) -> Tensor<3> {
    let u: Vec<f32> = (0..h).map(|k| k as f32 / (h - 1) as f32).collect();
    let u = Tensor::<3>::from_data(TensorData::new(u, [1, h, 1]), &g0.device());
    let (a, b) = (g0.clone().unsqueeze_dim::<3>(1), g_goal.clone().unsqueeze_dim::<3>(1));
    a.clone() + (b - a) * u
}

/// The line from g_0 that reaches g_goal at row `k[i]` of sequence i and holds it (B, h, C); the
/// straight line over all `h` rows without `k`.
fn paced_line(g0: &Tensor<2>, g_goal: &Tensor<2>, h: usize, k: Option<&[usize]>) -> Tensor<3> {
    let Some(k) = k else { return line(g0, g_goal, h) };
    let u: Vec<f32> = k.iter().flat_map(|&k| (0..h).map(move |r| (r as f32 / k.max(1) as f32).min(1.0))).collect();
    let u = Tensor::<3>::from_data(TensorData::new(u, [k.len(), h, 1]), &g0.device());
    let (a, b) = (g0.clone().unsqueeze_dim::<3>(1), g_goal.clone().unsqueeze_dim::<3>(1));
    a.clone() + (b - a) * u
}

/// (B, h, 1) mask: 1 on the rows before row `k[i]` of sequence i, 0 from it on.
fn before_rows(k: &[usize], h: usize, device: &Device) -> Tensor<3> {
    let m: Vec<f32> = k.iter().flat_map(|&k| (0..h).map(move |r| if r < k { 1.0 } else { 0.0 })).collect();
    Tensor::from_data(TensorData::new(m, [k.len(), h, 1]), device)
}

/// ε_θ's input: x (B, H, C), with the context's channels after its own when there is one.
fn with_context(x: Tensor<3>, context: Option<&Tensor<3>>) -> Tensor<3> {
    match context {
        Some(c) => Tensor::cat(vec![x, c.clone()], 2),
        None => x,
    }
}

/// Inpainting of rows 0 and H−1 with the rows of `g` itself.
fn endpoints_of(g: &Tensor<3>) -> Inpaint {
    let [_, h, _] = g.dims();
    Inpaint::endpoints(row(g, 0), row(g, h - 1), h)
}

/// Per row of probabilities `p` (B, K): the smallest class k ∈ 1 … K whose cumulative probability
/// reaches `q` (K when rounding leaves the sum below q).
fn quantile_class(p: Tensor<2>, q: f64) -> Tensor<1> {
    let [_, classes] = p.dims();
    let below = p.cumsum(1).lower_elem(q).int().sum_dim(1).float().squeeze_dim::<1>(1);
    below.add_scalar(1.0).clamp_max(classes as f64)
}

#[cfg(test)]
mod tests {
    use super::{before_rows, paced_line, quantile_class};
    use burn::prelude::*;

    #[test]
    fn a_paced_line_reaches_the_goal_at_its_row_and_holds_it() {
        let device = crate::nn::device::DeviceSpec::Cpu.device();
        let g0 = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 0.0], [1, 2]), &device);
        let g1 = Tensor::<2>::from_data(TensorData::new(vec![4.0f32, -4.0], [1, 2]), &device);
        let v = |t: Tensor<3>| t.into_data().try_to_vec::<f32>().unwrap();
        let paced = v(paced_line(&g0, &g1, 6, Some(&[2])));
        assert_eq!(paced, vec![0.0, 0.0, 2.0, -2.0, 4.0, -4.0, 4.0, -4.0, 4.0, -4.0, 4.0, -4.0]);
        let full = v(paced_line(&g0, &g1, 5, None));
        assert_eq!(full, vec![0.0, 0.0, 1.0, -1.0, 2.0, -2.0, 3.0, -3.0, 4.0, -4.0]);
        assert_eq!(v(before_rows(&[2, 4], 4, &device)), vec![1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn the_quantile_class_is_the_first_whose_cumulative_probability_reaches_q() {
        let device = crate::nn::device::DeviceSpec::Cpu.device();
        let p = Tensor::<2>::from_data(
            TensorData::new(vec![0.1f32, 0.2, 0.4, 0.3, 0.5, 0.4999, 0.0, 0.0], [2, 4]),
            &device,
        );
        let k = |q: f64| quantile_class(p.clone(), q).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(k(0.05), vec![1.0, 1.0]);
        assert_eq!(k(0.3), vec![2.0, 1.0]);
        assert_eq!(k(0.31), vec![3.0, 1.0]);
        assert_eq!(k(1.0), vec![4.0, 4.0], "a sum rounded below q ends at the last class");
    }
}
