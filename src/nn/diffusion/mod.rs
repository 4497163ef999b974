//! Diffusion schedule and reverse-process schedulers (reference §2.7), in the style of
//! diffusers-rs: a [`NoiseSchedule`] of host buffers (computed in f64), small scheduler structs
//! with `timesteps()` and `step()`, and [`sample`], the loop that composes a scheduler, an ε̂
//! function and inpainting. Nothing here knows about the U-Net or DTAMP.
//!
//! Notation: n ∈ {0..N−1} the diffusion step, β_n, α_n = 1 − β_n, ᾱ_n = Π_{m≤n} α_m,
//! x_n = √ᾱ_n x_0 + √(1−ᾱ_n) ε, x̂_0 = √(1/ᾱ_n) x_n − √(1/ᾱ_n − 1) ε̂.

pub mod planner;
pub mod unet;

use crate::nn::config::{PlannerConfig, SamplerKind};
use crate::nn::rng::Noise;
use burn::prelude::*;

/// The cosine schedule's buffers, f64 on the host (uploaded as f32 scalars where used).
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseSchedule {
    pub betas: Vec<f64>,
    pub alphas: Vec<f64>,
    pub alphas_cumprod: Vec<f64>,
    /// [1, ᾱ_0, …, ᾱ_{N−2}].
    pub alphas_cumprod_prev: Vec<f64>,
    /// log max(β_n (1 − ᾱ_{n−1}) / (1 − ᾱ_n), 1e-20).
    pub posterior_log_variance: Vec<f64>,
    /// c1_n = β_n √ᾱ_{n−1} / (1 − ᾱ_n) (coefficient of x̂_0 in the posterior mean).
    pub posterior_c1: Vec<f64>,
    /// c2_n = (1 − ᾱ_{n−1}) √α_n / (1 − ᾱ_n) (coefficient of x_n).
    pub posterior_c2: Vec<f64>,
}

impl NoiseSchedule {
    /// Nichol & Dhariwal's cosine schedule with offset `s`, β clipped to [0, 0.999], N = `steps`.
    pub fn cosine(steps: usize, s: f64) -> NoiseSchedule {
        let m = steps + 1;
        let f = |x: f64| (((x / m as f64) + s) / (1.0 + s) * std::f64::consts::FRAC_PI_2).cos().powi(2);
        // linspace(0, m, m): m points from 0 to m inclusive.
        let xs: Vec<f64> = (0..m).map(|i| i as f64 * m as f64 / (m - 1) as f64).collect();
        let abar: Vec<f64> = xs.iter().map(|&x| f(x) / f(0.0)).collect();
        let betas: Vec<f64> = (0..steps).map(|n| (1.0 - abar[n + 1] / abar[n]).clamp(0.0, 0.999)).collect();
        let alphas: Vec<f64> = betas.iter().map(|b| 1.0 - b).collect();
        let alphas_cumprod: Vec<f64> = alphas
            .iter()
            .scan(1.0, |acc, a| {
                *acc *= a;
                Some(*acc)
            })
            .collect();
        let alphas_cumprod_prev: Vec<f64> =
            std::iter::once(1.0).chain(alphas_cumprod[..steps - 1].iter().copied()).collect();
        let mut posterior_log_variance = Vec::with_capacity(steps);
        let mut posterior_c1 = Vec::with_capacity(steps);
        let mut posterior_c2 = Vec::with_capacity(steps);
        for n in 0..steps {
            let (b, a, ab, abp) = (betas[n], alphas[n], alphas_cumprod[n], alphas_cumprod_prev[n]);
            posterior_log_variance.push((b * (1.0 - abp) / (1.0 - ab)).max(1e-20).ln());
            posterior_c1.push(b * abp.sqrt() / (1.0 - ab));
            posterior_c2.push((1.0 - abp) * a.sqrt() / (1.0 - ab));
        }
        NoiseSchedule {
            betas,
            alphas,
            alphas_cumprod,
            alphas_cumprod_prev,
            posterior_log_variance,
            posterior_c1,
            posterior_c2,
        }
    }

    /// N.
    pub fn len(&self) -> usize {
        self.betas.len()
    }

    pub fn is_empty(&self) -> bool {
        self.betas.is_empty()
    }

    /// x_n = √ᾱ_n x_0 + √(1−ᾱ_n) ε with one step n per batch element.
    pub fn q_sample(&self, x0: Tensor<3>, eps: Tensor<3>, n: &[usize]) -> Tensor<3> {
        let (a, s) = self.coefficients(n, &x0.device());
        x0 * a + eps * s
    }

    /// (√ᾱ_n, √(1 − ᾱ_n)) per sample, each (B, 1, 1).
    pub fn coefficients(&self, n: &[usize], device: &Device) -> (Tensor<3>, Tensor<3>) {
        let a = per_sample(n.iter().map(|&k| self.alphas_cumprod[k].sqrt()), device);
        let s = per_sample(n.iter().map(|&k| (1.0 - self.alphas_cumprod[k]).sqrt()), device);
        (a, s)
    }

    /// x̂_0 from x_n and ε̂ at one step n (no clamp).
    pub fn predict_x0(&self, x: Tensor<3>, eps: Tensor<3>, n: usize) -> Tensor<3> {
        let ab = self.alphas_cumprod[n];
        x.mul_scalar((1.0 / ab).sqrt()) - eps.mul_scalar((1.0 / ab - 1.0).sqrt())
    }
}

/// (B, 1, 1) tensor of per-sample coefficients.
fn per_sample(values: impl Iterator<Item = f64>, device: &Device) -> Tensor<3> {
    let v: Vec<f32> = values.map(|x| x as f32).collect();
    let b = v.len();
    Tensor::from_data(TensorData::new(v, [b, 1, 1]), device)
}

/// A reverse-process scheduler: the steps it visits and one denoising step.
pub trait Scheduler {
    /// The diffusion steps n visited, in order (descending).
    fn timesteps(&self) -> &[usize];
    /// Scale of the initial noise x ~ scale · N(0, I).
    fn init_noise_scale(&self) -> f64;
    /// Whether step `i` (index into `timesteps`) consumes fresh noise.
    fn needs_noise(&self, i: usize) -> bool;
    /// x at the next (lower) step from x at `timesteps()[i]` and ε̂; `noise` ~ N(0, I) when
    /// `needs_noise(i)`.
    fn step(&self, i: usize, x: Tensor<3>, eps: Tensor<3>, noise: Option<Tensor<3>>) -> Tensor<3>;
}

fn clip(x0: Tensor<3>, clip_x0: Option<f64>) -> Tensor<3> {
    match clip_x0 {
        Some(c) => x0.clamp(-c, c),
        None => x0,
    }
}

/// The two full-length samplers, over all N steps from n = N−1 down to 0 (x̂_0 unclamped by default):
/// - [`StepRule::Ddpm`], the released code's: the DDPM posterior μ = c1 x̂_0 + c2 x_n,
///   x_{n−1} = μ + 1[n>0] exp(½ logvar_n) · (noise_scale · z);
/// - [`StepRule::PaperEq10`], the paper's eq. (10): g^{n−1} = √ᾱ_{n−1} x̂_0 + √(1 − ᾱ_{n−1}) ·
///   noise_scale · z (the fresh-noise re-diffusion of x̂_0; the released code never used it).
#[derive(Debug, Clone)]
pub struct FullStepScheduler {
    schedule: NoiseSchedule,
    timesteps: Vec<usize>,
    noise_scale: f64,
    clip_x0: Option<f64>,
    rule: StepRule,
}

/// The update rule of a [`FullStepScheduler`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepRule {
    Ddpm,
    PaperEq10,
}

impl FullStepScheduler {
    pub fn new(schedule: &NoiseSchedule, rule: StepRule, noise_scale: f64, clip_x0: Option<f64>) -> Self {
        FullStepScheduler {
            schedule: schedule.clone(),
            timesteps: (0..schedule.len()).rev().collect(),
            noise_scale,
            clip_x0,
            rule,
        }
    }
}

impl Scheduler for FullStepScheduler {
    fn timesteps(&self) -> &[usize] {
        &self.timesteps
    }

    fn init_noise_scale(&self) -> f64 {
        self.noise_scale
    }

    fn needs_noise(&self, i: usize) -> bool {
        self.timesteps[i] > 0
    }

    fn step(&self, i: usize, x: Tensor<3>, eps: Tensor<3>, noise: Option<Tensor<3>>) -> Tensor<3> {
        let n = self.timesteps[i];
        let s = &self.schedule;
        let x0 = clip(s.predict_x0(x.clone(), eps, n), self.clip_x0);
        match self.rule {
            StepRule::Ddpm => {
                let mean = x0.mul_scalar(s.posterior_c1[n]) + x.mul_scalar(s.posterior_c2[n]);
                match noise {
                    Some(z) if n > 0 => {
                        mean + z.mul_scalar((0.5 * s.posterior_log_variance[n]).exp() * self.noise_scale)
                    }
                    _ => mean,
                }
            }
            StepRule::PaperEq10 => match noise {
                Some(z) if n > 0 => {
                    let abp = s.alphas_cumprod_prev[n];
                    x0.mul_scalar(abp.sqrt()) + z.mul_scalar((1.0 - abp).sqrt() * self.noise_scale)
                }
                _ => x0,
            },
        }
    }
}

/// DDIM (Song et al. 2021) on k ≪ N evenly spaced steps τ_0 = N−1 > … > τ_{k−1} = 0:
/// x_{τ'} = √ᾱ_{τ'} x̂_0 + √(1 − ᾱ_{τ'} − σ²) ε̂ + σ · noise_scale · z, with
/// σ = η √((1 − ᾱ_{τ'})/(1 − ᾱ_τ)) √(1 − ᾱ_τ/ᾱ_{τ'}) and ᾱ after the last step = 1.
/// With `clip_x0`, ε̂ is recomputed from the clipped x̂_0.
#[derive(Debug, Clone)]
pub struct DdimScheduler {
    schedule: NoiseSchedule,
    timesteps: Vec<usize>,
    eta: f64,
    noise_scale: f64,
    clip_x0: Option<f64>,
}

impl DdimScheduler {
    pub fn new(schedule: &NoiseSchedule, steps: usize, eta: f64, noise_scale: f64, clip_x0: Option<f64>) -> Self {
        let n = schedule.len();
        let k = steps.clamp(1, n);
        let mut timesteps: Vec<usize> = if k == 1 {
            vec![n - 1]
        } else {
            (0..k).map(|j| ((n - 1) as f64 * (1.0 - j as f64 / (k - 1) as f64)).round() as usize).collect()
        };
        timesteps.dedup();
        DdimScheduler { schedule: schedule.clone(), timesteps, eta, noise_scale, clip_x0 }
    }

    fn alpha_bar_after(&self, i: usize) -> f64 {
        self.timesteps.get(i + 1).map_or(1.0, |&m| self.schedule.alphas_cumprod[m])
    }

    fn sigma(&self, i: usize) -> f64 {
        let ab = self.schedule.alphas_cumprod[self.timesteps[i]];
        let abp = self.alpha_bar_after(i);
        self.eta * ((1.0 - abp) / (1.0 - ab)).sqrt() * (1.0 - ab / abp).max(0.0).sqrt()
    }
}

impl Scheduler for DdimScheduler {
    fn timesteps(&self) -> &[usize] {
        &self.timesteps
    }

    fn init_noise_scale(&self) -> f64 {
        self.noise_scale
    }

    fn needs_noise(&self, i: usize) -> bool {
        self.sigma(i) > 0.0
    }

    fn step(&self, i: usize, x: Tensor<3>, eps: Tensor<3>, noise: Option<Tensor<3>>) -> Tensor<3> {
        let n = self.timesteps[i];
        let ab = self.schedule.alphas_cumprod[n];
        let abp = self.alpha_bar_after(i);
        let x0 = self.schedule.predict_x0(x.clone(), eps.clone(), n);
        let (x0, eps) = match self.clip_x0 {
            Some(c) => {
                let x0 = x0.clamp(-c, c);
                let eps = (x - x0.clone().mul_scalar(ab.sqrt())).mul_scalar(1.0 / (1.0 - ab).sqrt());
                (x0, eps)
            }
            None => (x0, eps),
        };
        let sigma = self.sigma(i);
        let dir = (1.0 - abp - sigma * sigma).max(0.0).sqrt();
        let out = x0.mul_scalar(abp.sqrt()) + eps.mul_scalar(dir);
        match noise {
            Some(z) if sigma > 0.0 => out + z.mul_scalar(sigma * self.noise_scale),
            _ => out,
        }
    }
}

/// The scheduler a [`PlannerConfig`] (or a caller's override) asks for.
pub fn scheduler_for(schedule: &NoiseSchedule, sampler: SamplerKind, cfg: &PlannerConfig) -> Box<dyn Scheduler> {
    let clip_x0 = (cfg.clip_x0 > 0.0).then_some(cfg.clip_x0);
    match sampler {
        SamplerKind::Ddpm => Box::new(FullStepScheduler::new(schedule, StepRule::Ddpm, cfg.noise_scale, clip_x0)),
        SamplerKind::Ddim => {
            Box::new(DdimScheduler::new(schedule, cfg.ddim_steps, cfg.ddim_eta, cfg.noise_scale, clip_x0))
        }
        SamplerKind::PaperEq10 => {
            Box::new(FullStepScheduler::new(schedule, StepRule::PaperEq10, cfg.noise_scale, clip_x0))
        }
    }
}

/// Rows of a sequence held fixed during sampling (conditioning by inpainting): (row, (B, C) value).
#[derive(Debug, Clone, Default)]
pub struct Inpaint {
    pub rows: Vec<(usize, Tensor<2>)>,
}

impl Inpaint {
    /// Fixes row 0 to g_0 and row H−1 to g_goal.
    pub fn endpoints(g0: Tensor<2>, g_goal: Tensor<2>, horizon: usize) -> Inpaint {
        Inpaint { rows: vec![(0, g0), (horizon - 1, g_goal)] }
    }

    /// x with the fixed rows overwritten (a differentiable `slice_assign`).
    pub fn apply(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, _, c] = x.dims();
        self.rows.iter().fold(x, |x, (row, v)| x.slice_assign([0..b, *row..*row + 1, 0..c], v.clone().unsqueeze_dim(1)))
    }

    /// (1, H, 1) mask: 0 on fixed rows, 1 elsewhere (zeroes ε and ε̂ there in the loss).
    pub fn free_mask(&self, horizon: usize, device: &Device) -> Tensor<3> {
        let mut m = vec![1f32; horizon];
        for (row, _) in &self.rows {
            m[*row] = 0.0;
        }
        Tensor::from_data(TensorData::new(m, [1, horizon, 1]), device)
    }
}

/// Runs a scheduler from x = init_noise_scale · z, inpainting after every step.
/// `eps_fn(x, n)` returns ε̂ at step n. Noise comes from `noise`, so a seed fixes the sample.
pub fn sample<F>(
    scheduler: &dyn Scheduler,
    mut eps_fn: F,
    shape: [usize; 3],
    inpaint: &Inpaint,
    device: &Device,
    noise: &mut Noise,
) -> Tensor<3>
where
    F: FnMut(Tensor<3>, usize) -> Tensor<3>,
{
    let mut x = inpaint.apply(noise.gaussian(shape, device).mul_scalar(scheduler.init_noise_scale()));
    for (i, &n) in scheduler.timesteps().iter().enumerate() {
        let eps = eps_fn(x.clone(), n);
        let z = scheduler.needs_noise(i).then(|| noise.gaussian(shape, device));
        x = inpaint.apply(scheduler.step(i, x, eps, z));
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, rel: f64) -> bool {
        (a - b).abs() <= rel * b.abs()
    }

    #[test]
    fn cosine_schedule_matches_the_reference_values() {
        let s = NoiseSchedule::cosine(300, 0.008);
        assert_eq!(s.len(), 300);
        for (got, want, what) in [
            (s.betas[0], 1.565e-4, "β_0"),
            (s.betas[1], 2.105e-4, "β_1"),
            (s.betas[150], 1.052e-2, "β_150"),
            (s.betas[299], 0.999, "β_299"),
            (s.alphas_cumprod[0], 0.999844, "ᾱ_0"),
            (s.alphas_cumprod[150], 0.48865, "ᾱ_150"),
            (s.alphas_cumprod[299], 2.70e-8, "ᾱ_299"),
        ] {
            assert!(close(got, want, 2e-3), "{what}: {got} vs {want}");
        }
        let s = NoiseSchedule::cosine(200, 0.008);
        assert!(close(s.betas[0], 2.550e-4, 2e-3), "N=200 β_0 = {}", s.betas[0]);
        assert!(close(s.alphas_cumprod[199], 6.07e-8, 2e-3), "N=200 ᾱ_199 = {}", s.alphas_cumprod[199]);
        assert_eq!(s.alphas_cumprod_prev[0], 1.0);
        assert_eq!(s.alphas_cumprod_prev[1], s.alphas_cumprod[0]);
    }

    #[test]
    fn ddim_timesteps_span_the_chain() {
        let s = NoiseSchedule::cosine(300, 0.008);
        let d = DdimScheduler::new(&s, 10, 0.0, 1.0, None);
        assert_eq!(d.timesteps().len(), 10);
        assert_eq!(d.timesteps()[0], 299);
        assert_eq!(*d.timesteps().last().unwrap(), 0);
        assert!(d.timesteps().windows(2).all(|w| w[0] > w[1]));
        assert!(!d.needs_noise(0), "η = 0 is deterministic");
        assert!(DdimScheduler::new(&s, 10, 1.0, 1.0, None).needs_noise(0));
    }
}
