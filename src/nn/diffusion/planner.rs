//! The latent diffusion milestone planner (reference §2.7, paper §3.3–3.4): ε_θ (the temporal
//! U-Net) plus the noise schedule, conditioned on g_0 and g_goal by inpainting rows 0 and H−1.
//!
//! (Design notes: docs/design.md, "Module notes", `nn/diffusion/planner.rs`.)

use crate::nn::config::{NnConfig, PlannerConfig, Prediction, UnetConfig};
use crate::nn::diffusion::unet::{DeltaCondition, TemporalUnet};
use crate::nn::diffusion::{Inpaint, NoiseSchedule, sample, scheduler_for};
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
}

impl Planner {
    /// A planner over sequences of `horizon` latents of size `transition_dim`, with N = `steps`.
    pub fn new(
        unet: &UnetConfig,
        transition_dim: usize,
        horizon: usize,
        steps: usize,
        cosine_s: f64,
        device: &Device,
    ) -> Planner {
        Planner {
            unet: TemporalUnet::new(unet, transition_dim, device),
            schedule: NoiseSchedule::cosine(steps, cosine_s),
            horizon,
            condition_dropout: unet.condition_dropout,
            latent_scale: 1.0,
            prediction: Prediction::Epsilon,
        }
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

    /// The planner over D-dimensional milestones described by `nn`.
    pub fn from_config(nn: &NnConfig, device: &Device) -> Planner {
        let d = &nn.diffusion;
        Planner::new(&nn.unet, nn.goal_dim, d.horizon, d.steps, d.cosine_s, device)
            .with_latent_scale(d.latent_scale)
            .with_prediction(d.prediction)
    }

    pub fn schedule(&self) -> &NoiseSchedule {
        &self.schedule
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Diffusion loss on clean sequences g (B, H, C) with endpoints inpainted: mean squared error
    /// of ε̂ against ε (or of x̂_0 against g with `Prediction::X0`) over the free rows. `delta` (B)
    /// is Δ/Δ_max of each sequence; required iff the U-Net is Δ-conditioned.
    pub fn loss(&self, g: Tensor<3>, delta: Option<Tensor<1>>, rng: &mut impl Rng) -> Result<Tensor<1>> {
        let [b, h, c] = g.dims();
        if h != self.horizon {
            bail!("diffusion loss: sequences have {h} rows but diffusion.horizon = {}", self.horizon);
        }
        let device = g.device();
        let g = g.mul_scalar(self.latent_scale);
        let steps: Vec<usize> = (0..b).map(|_| rng.random_range(0..self.schedule.len())).collect();
        let inpaint = endpoints_of(&g);
        let free = inpaint.free_mask(h, &device);
        let eps = gaussian_like([b, h, c], &device, rng) * free.clone();
        let x = inpaint.apply(self.schedule.q_sample(g.clone(), eps.clone(), &steps));
        let cond = match (self.unet.is_delta_conditioned(), delta) {
            (true, Some(value)) => Some(DeltaCondition {
                value: value.unsqueeze_dim(1),
                keep: bernoulli_column(b, 1.0 - self.condition_dropout, &device, rng),
            }),
            (true, None) => bail!("diffusion loss: unet.delta_condition = true needs Δ/Δ_max for every sequence"),
            (false, _) => None,
        };
        let n = Tensor::<1>::from_data(TensorData::new(steps.iter().map(|&k| k as f32).collect(), [b]), &device);
        let out = self.unet.forward(x, n, cond.as_ref()) * free.clone();
        let target = match self.prediction {
            Prediction::Epsilon => eps,
            Prediction::X0 => g * free,
        };
        Ok((out - target).powi_scalar(2).mean())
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
        let [b, c] = g0.dims();
        let device = g0.device();
        if opts.guidance && !self.unet.is_delta_conditioned() {
            bail!("planner.guidance needs a U-Net trained with unet.delta_condition = true");
        }
        let s = self.latent_scale;
        let scaled = PlannerConfig { clip_x0: opts.clip_x0 * s, ..opts.clone() };
        let scheduler = scheduler_for(&self.schedule, opts.sampler, &scaled);
        let inpaint = Inpaint::endpoints(g0.mul_scalar(s), g_goal.mul_scalar(s), self.horizon);
        let guided = opts.guidance.then(|| {
            let keep: Vec<f32> = (0..2 * b).map(|i| if i < b { 0.0 } else { 1.0 }).collect();
            DeltaCondition {
                value: Tensor::full([2 * b, 1], opts.delta_target as f32, &device),
                keep: Tensor::from_data(TensorData::new(keep, [2 * b, 1]), &device),
            }
        });
        let beta = opts.guidance_beta;
        let net = |x: Tensor<3>, n: usize| match &guided {
            None => self.unet.forward(x, Tensor::full([b], n as f32, &device), None),
            Some(cond) => {
                let both = self.unet.forward(
                    Tensor::cat(vec![x.clone(), x], 0),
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
        };
        Ok(sample(scheduler.as_ref(), eps_fn, [b, self.horizon, c], &inpaint, &device, noise).div_scalar(s))
    }
}

/// Inpainting of rows 0 and H−1 with the rows of `g` itself.
fn endpoints_of(g: &Tensor<3>) -> Inpaint {
    let [_, h, _] = g.dims();
    Inpaint::endpoints(g.clone().narrow(1, 0, 1).squeeze_dim(1), g.clone().narrow(1, h - 1, 1).squeeze_dim(1), h)
}
