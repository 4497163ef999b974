//! `dtamp probe-planner`: how good is a trained run's milestone planner, and how much better does it
//! get with more training? The encoders are frozen: every frame is encoded once into its milestone
//! code g(s) = [g^a ; g^c], so the planner alone can be measured and trained quickly.
//!
//! (Design notes: docs/design.md, "Module notes", `train/probe.rs`.)

use crate::agent::to_vec;
use crate::data::augment::AugmentConfig;
use crate::data::batch::{play_data, sampler_config};
use crate::data::sampler::Sampler;
use crate::data::store::Dataset;
use crate::nn::config::{NnConfig, PlanCondition, PlannerConfig, Prediction};
use crate::nn::diffusion::planner::Planner;
use crate::nn::dtamp::normalize_halves;
use crate::nn::rng::Noise;
use crate::nn::trainer::Trainer;
use crate::run::{ProbeTarget, load_dtamp, run_config, run_networks};
use crate::train::codes::{Codes, condition_tensor, planner_update};
use crate::util::atomic_write;
use crate::util::progress_bar;
use crate::viz::plot::{Chart, Series, save_chart};
use anyhow::{Context, Result, bail};
use burn::module::Module;
use burn::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::Arc;

/// What `dtamp probe-planner` is asked (the command line's argument struct: its flags are these
/// fields).
#[derive(Debug, Clone, clap::Args)]
pub struct ProbeOpts {
    /// The run, its dataset and the output folder (default: RUN/probe-planner).
    #[command(flatten)]
    pub target: ProbeTarget,
    /// Planner updates on the frozen milestone codes after the first measurement (0: measure only).
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    /// Learning rate of those updates (default: the run's `dtamp.lr`).
    #[arg(long)]
    pub lr: Option<f64>,
    /// Sequences per update (default: the run's `dtamp.batch_size`).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Start from a freshly initialised U-Net instead of the run's.
    #[arg(long)]
    pub fresh: bool,
    /// Width `unet.dim` of that fresh U-Net (default: the run's); implies `--fresh`.
    #[arg(long)]
    pub unet_dim: Option<usize>,
    /// `diffusion.latent_scale` of that fresh U-Net (default: the run's); implies `--fresh`.
    #[arg(long)]
    pub latent_scale: Option<f64>,
    /// `diffusion.prediction` of that fresh U-Net (default: the run's); implies `--fresh`.
    #[arg(long, value_enum)]
    pub prediction: Option<Prediction>,
    /// `diffusion.condition` of that fresh U-Net (default: the run's); implies `--fresh`.
    #[arg(long, value_enum)]
    pub condition: Option<PlanCondition>,
    /// `unet.dim_mults` of that fresh U-Net, e.g. `1,2,2` (default: the run's); implies `--fresh`.
    #[arg(long, value_delimiter = ',')]
    pub dim_mults: Option<Vec<usize>>,
    /// `diffusion.length_condition` on for that fresh U-Net (ε_θ conditioned on the plan's length,
    /// a head choosing it); implies `--fresh`. Needs the run's `goal_padding` and `delta_condition`.
    #[arg(long)]
    pub length_condition: bool,
    /// Also measure an exponential moving average of the updated weights with this decay β
    /// (`train.planner_ema`), e.g. 0.995.
    #[arg(long)]
    pub ema: Option<f64>,
    /// Held-out sequences (validation episodes) measured.
    #[arg(long, default_value_t = 64)]
    pub sequences: usize,
    /// Pad the held-out sequences to their goal as `diffusion.goal_padding` pads the training ones
    /// (each reaches its goal after k ~ U{1 … H−1} intervals and holds it): does the planner infer
    /// when the goal is reached?
    #[arg(long)]
    pub goal_padded: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Set by the caller (the command line parses `--device`).
    #[arg(skip = crate::nn::device::DeviceSpec::Cpu.device())]
    pub device: Device,
    #[arg(skip)]
    pub show_progress: bool,
}

impl ProbeOpts {
    /// The command line's defaults for `target` (2 000 updates of the run's own U-Net, 64 held-out
    /// sequences, seed 0, on the CPU).
    pub fn new(target: ProbeTarget) -> ProbeOpts {
        ProbeOpts {
            target,
            steps: 2000,
            lr: None,
            batch: None,
            fresh: false,
            unet_dim: None,
            latent_scale: None,
            prediction: None,
            condition: None,
            dim_mults: None,
            length_condition: false,
            ema: None,
            sequences: 64,
            goal_padded: false,
            seed: 0,
            device: crate::nn::device::DeviceSpec::Cpu.device(),
            show_progress: false,
        }
    }
}

/// Plan quality on the held-out sequences.
#[derive(Debug, Clone, Serialize)]
pub struct PlanStats {
    /// ε-prediction loss (mean over noise draws).
    pub diffusion_loss: f64,
    /// (diffusion step n, the loss at n) at a few fixed noise levels.
    pub loss_by_level: Vec<(usize, f64)>,
    /// Mean ‖ĝ_k − g_k‖² over interior milestones k = 1 … H−2.
    pub aligned: f64,
    /// Mean over interior ĝ_k of min_j ‖ĝ_k − g_j‖² (j over the sequence's interior milestones).
    pub nearest: f64,
    /// Fraction of interior ĝ_k with ‖ĝ_k − g_k‖² < δ.
    pub within_delta: f64,
    /// The same over the rows before each sequence's goal row only (where the plan must move; the
    /// held goal rows after it are easy).
    pub within_delta_moving: f64,
    /// Mean k̂ − k in rows: k is the first row of a held-out sequence equal to its goal, k̂ the first
    /// row of the plan within half the true spacing of g_goal (H − 1 when none). Negative: the plan
    /// arrives early.
    pub goal_row_bias: f64,
    /// Mean |k̂ − k| in rows.
    pub goal_row_error: f64,
    /// Mean |k̂ − k| of the length head's k̂ (a length-conditioned planner only).
    pub length_error: Option<f64>,
    /// The same plan distances when the planner is told each sequence's true Δ (a Δ-conditioned
    /// U-Net only), or with `diffusion.length_condition` its true length k: how much of the error is
    /// not knowing the plan's length.
    pub given_delta: Option<Box<PlanStats>>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ProbeReport {
    pub run: String,
    pub sequences: usize,
    /// δ of the run's evaluation.
    pub delta: f64,
    /// Mean true spacing ‖g_{k+1} − g_k‖² (over consecutive rows that differ).
    pub spacing: f64,
    /// Whether the held-out sequences were padded to their goal (`--goal-padded`).
    pub goal_padded: bool,
    /// The renormalised straight line between g_0 and g_{H−1} (no loss).
    pub straight_line: PlanStats,
    /// The run's planner.
    pub before: PlanStats,
    /// After `steps` more updates (absent when steps = 0).
    pub after: Option<PlanStats>,
    /// The moving average of those updates' weights (`--ema`).
    pub after_ema: Option<PlanStats>,
    /// Its decay β.
    pub ema: Option<f64>,
    pub steps: usize,
    pub lr: f64,
    pub batch: usize,
    pub fresh: bool,
    /// `unet.dim` and `diffusion.latent_scale` of the probed U-Net.
    pub unet_dim: usize,
    pub latent_scale: f64,
    /// `diffusion.prediction` of the probed U-Net (its diffusion loss is the error of that output).
    pub prediction: Prediction,
    /// `diffusion.condition` of the probed U-Net.
    pub condition: PlanCondition,
    /// `unet.dim_mults` of the probed U-Net.
    pub dim_mults: Vec<usize>,
    /// `diffusion.length_condition` of the probed U-Net.
    pub length_condition: bool,
    /// Wall seconds per planner update (data included; NaN without updates).
    pub update_s: f64,
    /// (update, training loss) every 50 updates.
    pub losses: Vec<(usize, f64)>,
}

fn sq_dist(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum()
}

/// Distances of planned interior milestones `plan` (B × (H−2) × D) to the true ones `g` (B × H × D):
/// mean aligned and nearest distance, the share within δ, and that share over the rows before each
/// sequence's goal row (`goal_rows`).
fn plan_distances(plan: &[f32], g: &[f32], goal_rows: &[usize], h: usize, d: usize, delta: f64) -> PlanDistances {
    let b = goal_rows.len();
    let (mut aligned, mut nearest, mut within, mut moving, mut moving_within) = (0.0, 0.0, 0usize, 0usize, 0usize);
    for i in 0..b {
        for k in 1..h - 1 {
            let p = &plan[(i * (h - 2) + k - 1) * d..][..d];
            let a = sq_dist(p, &g[(i * h + k) * d..][..d]);
            aligned += a;
            within += usize::from(a < delta);
            if k < goal_rows[i] {
                moving += 1;
                moving_within += usize::from(a < delta);
            }
            nearest += (1..h - 1).map(|j| sq_dist(p, &g[(i * h + j) * d..][..d])).fold(f64::INFINITY, f64::min);
        }
    }
    let n = (b * (h - 2)) as f64;
    PlanDistances {
        aligned: aligned / n,
        nearest: nearest / n,
        within: within as f64 / n,
        within_moving: moving_within as f64 / moving.max(1) as f64,
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct PlanDistances {
    aligned: f64,
    nearest: f64,
    within: f64,
    within_moving: f64,
}

/// The held-out sequences: their codes (B, H, D) and Δ/Δ_max.
struct HeldOut {
    g: Tensor<3>,
    host: Vec<f32>,
    delta: Tensor<1>,
    /// Per sequence: the first row equal to its goal (H − 1 unless goal-padded).
    goal_rows: Vec<usize>,
    /// Mean true spacing of consecutive rows that differ.
    spacing: f64,
}

/// Mean k̂ − k and |k̂ − k| of plans (B, H − 2 interior rows, D) against the sequences' goal rows.
fn goal_rows(plan: &[f32], set: &HeldOut, b: usize, h: usize, d: usize) -> (f64, f64) {
    let (mut bias, mut error) = (0.0, 0.0);
    for i in 0..b {
        let goal = &set.host[(i * h + h - 1) * d..][..d];
        let k_hat = (1..h - 1)
            .find(|&j| sq_dist(&plan[(i * (h - 2) + j - 1) * d..][..d], goal) < 0.5 * set.spacing)
            .unwrap_or(h - 1);
        let diff = k_hat as f64 - set.goal_rows[i] as f64;
        bias += diff;
        error += diff.abs();
    }
    (bias / b as f64, error / b as f64)
}

fn measure(
    planner: &Planner,
    nn: &NnConfig,
    opts: &PlannerConfig,
    set: &HeldOut,
    delta: f64,
    seed: u64,
) -> Result<PlanStats> {
    let [b, h, d] = set.g.dims();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let draws = 8;
    let mut loss = 0.0;
    for _ in 0..draws {
        let l = planner.loss(set.g.clone(), Some(set.delta.clone()), &mut rng)?;
        loss += l.into_scalar::<f32>() as f64 / draws as f64;
    }
    // The loss at fixed noise levels: how well each stage of the reverse chain is learned.
    let n_steps = planner.schedule().len();
    let mut by_level = Vec::new();
    for q in [0.0, 0.1, 0.25, 0.5, 0.75, 0.95] {
        let n = ((q * n_steps as f64) as usize).min(n_steps - 1);
        let mut l = 0.0;
        for _ in 0..draws {
            let v = planner.loss_at(set.g.clone(), Some(set.delta.clone()), &vec![n; b], &mut rng)?;
            l += v.into_scalar::<f32>() as f64 / draws as f64;
        }
        by_level.push((n, l));
    }
    let g0 = set.g.clone().narrow(1, 0, 1).squeeze_dim::<2>(1);
    let g1 = set.g.clone().narrow(1, h - 1, 1).squeeze_dim::<2>(1);
    let length_error = match planner.planned_length(g0.clone(), g1.clone(), opts.length_quantile) {
        Some(k) => {
            let k = to_vec(k.unsqueeze_dim::<2>(1))?;
            Some(k.iter().zip(&set.goal_rows).map(|(&a, &b)| (a as f64 - b as f64).abs()).sum::<f64>() / b as f64)
        }
        None => None,
    };
    let stats = |x: Tensor<3>, given_delta| -> Result<PlanStats> {
        let plan = normalize_halves(x.narrow(1, 1, h - 2), nn.half_dim());
        let plan = to_vec(plan.reshape([b * (h - 2), d]))?;
        let p = plan_distances(&plan, &set.host, &set.goal_rows, h, d, delta);
        let (goal_row_bias, goal_row_error) = goal_rows(&plan, set, b, h, d);
        Ok(PlanStats {
            diffusion_loss: loss,
            loss_by_level: by_level.clone(),
            aligned: p.aligned,
            nearest: p.nearest,
            within_delta: p.within,
            within_delta_moving: p.within_moving,
            goal_row_bias,
            goal_row_error,
            length_error,
            given_delta,
        })
    };
    let given_delta = if planner.unet().is_delta_conditioned() {
        let x =
            planner.sample_at(g0.clone(), g1.clone(), Some(set.delta.clone()), opts, &mut Noise::Shared(&mut rng))?;
        Some(Box::new(stats(x, None)?))
    } else {
        None
    };
    stats(planner.sample(g0, g1, opts, &mut Noise::Shared(&mut rng))?, given_delta)
}

/// The straight line from g_0 to g_{H−1}, each half renormalised.
fn straight_line(set: &HeldOut, nn: &NnConfig, delta: f64) -> Result<PlanStats> {
    let [b, h, d] = set.g.dims();
    let g0 = set.g.clone().narrow(1, 0, 1).squeeze_dim::<2>(1);
    let g1 = set.g.clone().narrow(1, h - 1, 1).squeeze_dim::<2>(1);
    let line = crate::nn::dtamp::straight_line(g0, g1, h, nn.half_dim()).narrow(1, 0, h - 2);
    let plan = to_vec(line.reshape([b * (h - 2), d]))?;
    let p = plan_distances(&plan, &set.host, &set.goal_rows, h, d, delta);
    let (goal_row_bias, goal_row_error) = goal_rows(&plan, set, b, h, d);
    Ok(PlanStats {
        diffusion_loss: f64::NAN,
        loss_by_level: Vec::new(),
        aligned: p.aligned,
        nearest: p.nearest,
        within_delta: p.within,
        within_delta_moving: p.within_moving,
        goal_row_bias,
        goal_row_error,
        length_error: None,
        given_delta: None,
    })
}

/// Runs the probe and writes `report.{md,json}` and `loss.png` into the output folder.
pub fn probe_planner(o: &ProbeOpts) -> Result<ProbeReport> {
    let cfg = run_config(&o.target.run)?;
    let out = o.target.out_dir("probe-planner")?;
    // Locked (and so proven writable) before the updates, not found read-only after them.
    let _lock = crate::util::lock::FolderLock::acquire(&out, "probe-planner")
        .with_context(|| format!("the probe's output folder {}", out.display()))?;
    if !cfg.train.method.trains_dtamp() {
        bail!("{}: a {} run has no planner", o.target.run.display(), cfg.train.method.name());
    }
    if o.sequences == 0 {
        bail!("--sequences must be ≥ 1");
    }
    let (nn, norm) = run_networks(&o.target.run, &cfg)?;
    if nn.diffusion.space == crate::nn::config::PlanSpace::State {
        bail!(
            "{}: the probe measures plans against recorded milestone codes; this run plans in state space \
             (diffusion.space = \"state\"), measure it with `evaluate` instead",
            o.target.run.display()
        );
    }
    let lr = o.lr.unwrap_or(nn.dtamp.lr);
    if !(lr.is_finite() && lr > 0.0) {
        bail!("--lr {lr}: must be a positive number");
    }
    let batch = o.batch.unwrap_or(nn.dtamp.batch_size);
    if batch == 0 {
        bail!("--batch must be ≥ 1");
    }
    let data_dir = o.target.dataset.clone().unwrap_or_else(|| PathBuf::from(&cfg.train.dataset));
    let ds = Dataset::open(&data_dir)?;
    if nn.obs == crate::nn::config::ObsMode::Rgb && ds.meta.static_size as usize != nn.image_size {
        bail!(
            "{}: the dataset stores {} px static images, the run's networks read {} px (image_size)",
            data_dir.display(),
            ds.meta.static_size,
            nn.image_size
        );
    }
    let train_data = Arc::new(play_data(&data_dir, &ds, false)?);
    let val_data = Arc::new(play_data(&data_dir, &ds, true)?);
    let sc = |b| crate::data::sampler::SamplerConfig { augment: AugmentConfig::NONE, ..sampler_config(&nn, b) };
    let train_dev = o.device.clone().autodiff();
    let trained = load_dtamp(&o.target.run, &nn, &train_dev)?;
    let model = trained.valid();
    let mut train_sampler = Sampler::new(Arc::clone(&train_data), sc(batch), o.seed ^ 0x50)
        .context("training episodes")?
        .with_state_normalizer(norm.clone());
    let mut val_sampler = Sampler::new(Arc::clone(&val_data), sc(o.sequences), o.seed ^ 0x51)
        .context("validation episodes")?
        .with_state_normalizer(norm);
    let val_codes = Codes::encode(&model, &nn, &val_sampler, val_data.frames(), &o.device)?;

    let h = nn.diffusion.horizon;
    let (mut frames, deltas) = val_sampler.next_sequences();
    if o.goal_padded {
        crate::train::codes::pad_to_goal(&mut frames, h, &mut ChaCha8Rng::seed_from_u64(o.seed ^ 0x53));
    }
    let goal_rows: Vec<usize> =
        frames.chunks(h).map(|seq| seq.iter().position(|&f| f == seq[h - 1]).expect("the goal row")).collect();
    let g = val_codes.gather(&frames, h, &o.device);
    let host = to_vec(g.clone().reshape([o.sequences * h, nn.goal_dim]))?;
    let d = nn.goal_dim;
    let steps: Vec<f64> = (0..o.sequences)
        .flat_map(|i| (0..h - 1).map(move |k| (i, k)))
        .filter(|&(i, k)| frames[i * h + k] != frames[i * h + k + 1])
        .map(|(i, k)| sq_dist(&host[(i * h + k) * d..][..d], &host[(i * h + k + 1) * d..][..d]))
        .collect();
    let spacing = steps.iter().sum::<f64>() / steps.len() as f64;
    let mut fresh_nn = nn.clone();
    fresh_nn.diffusion.length_condition |= o.length_condition;
    let cond = condition_tensor(&fresh_nn.diffusion, &deltas, &goal_rows, h, &o.device);
    let set = HeldOut { g, host, delta: cond, goal_rows, spacing };
    let plan_opts = cfg.eval.planner(&nn.planner);
    let delta = cfg.eval.delta;
    let straight = straight_line(&set, &nn, delta)?;
    let fresh = o.fresh
        || o.unet_dim.is_some()
        || o.latent_scale.is_some()
        || o.prediction.is_some()
        || o.condition.is_some()
        || o.dim_mults.is_some()
        || o.length_condition;
    fresh_nn.unet.dim = o.unet_dim.unwrap_or(nn.unet.dim);
    fresh_nn.unet.dim_mults = o.dim_mults.clone().unwrap_or_else(|| nn.unet.dim_mults.clone());

    fresh_nn.diffusion.latent_scale = o.latent_scale.unwrap_or(nn.diffusion.latent_scale);
    fresh_nn.diffusion.prediction = o.prediction.unwrap_or(nn.diffusion.prediction);
    fresh_nn.diffusion.condition = o.condition.unwrap_or(nn.diffusion.condition);
    fresh_nn
        .validate()
        .context("the fresh U-Net's settings (--unet-dim, --dim-mults, --latent-scale, --length-condition)")?;
    let start = if fresh { Planner::from_config(&fresh_nn, &train_dev) } else { trained.planner };
    let before = measure(&start.valid(), &nn, &plan_opts, &set, delta, o.seed)?;

    if let Some(b) = o.ema
        && !(b.is_finite() && (0.0..1.0).contains(&b))
    {
        bail!("--ema {b}: the decay must be in [0, 1)");
    }
    let mut losses = Vec::new();
    let mut update_s = f64::NAN;
    let mut after_ema = None;
    let after = if o.steps > 0 {
        // The training frames are encoded only when the planner is trained further.
        let train_codes = Codes::encode(&model, &nn, &train_sampler, train_data.frames(), &o.device)?;
        let mut avg = o.ema.map(|b| crate::nn::ema::Ema::new(b, start.clone()));
        let mut trainer = Trainer::new(start, lr, nn.dtamp.adam_eps, nn.dtamp.grad_clip);
        let mut rng = ChaCha8Rng::seed_from_u64(o.seed ^ 0x52);
        let bar = progress_bar(o.steps as u64, o.show_progress, "planner updates");
        let mut window = 0.0;
        let t0 = std::time::Instant::now();
        for step in 0..o.steps {
            let v = planner_update(
                &mut trainer,
                &train_codes,
                &mut train_sampler,
                &fresh_nn.diffusion,
                &mut rng,
                &train_dev,
            )?;
            window += v;
            if let Some(a) = avg.as_mut() {
                a.refresh(&trainer.model, step + 1);
            }
            if (step + 1) % 50 == 0 || step + 1 == o.steps {
                let n = (step % 50 + 1) as f64;
                losses.push((step + 1, window / n));
                bar.set_message(format!("loss {:.4}", window / n));
                window = 0.0;
            }
            bar.inc(1);
        }
        bar.finish_and_clear();
        update_s = t0.elapsed().as_secs_f64() / o.steps as f64;
        if let Some(a) = avg {
            after_ema = Some(measure(&a.average().valid(), &nn, &plan_opts, &set, delta, o.seed)?);
        }
        Some(measure(&trainer.model.valid(), &nn, &plan_opts, &set, delta, o.seed)?)
    } else {
        None
    };
    let report = ProbeReport {
        run: o.target.run.display().to_string(),
        sequences: o.sequences,
        delta,
        spacing: set.spacing,
        goal_padded: o.goal_padded,
        straight_line: straight,
        before,
        after,
        after_ema,
        ema: o.ema,
        steps: o.steps,
        lr,
        batch,
        fresh,
        unet_dim: fresh_nn.unet.dim,
        latent_scale: fresh_nn.diffusion.latent_scale,
        prediction: fresh_nn.diffusion.prediction,
        condition: fresh_nn.diffusion.condition,
        dim_mults: fresh_nn.unet.dim_mults.clone(),
        length_condition: fresh_nn.diffusion.length_condition,
        update_s,
        losses,
    };
    atomic_write(&out.join("report.md"), report.markdown().as_bytes())?;
    atomic_write(&out.join("report.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    if !report.losses.is_empty() {
        let s = vec![Series {
            name: "diffusion loss".into(),
            points: report.losses.iter().map(|&(k, v)| [k as f64, v]).collect(),
        }];
        save_chart(
            &out.join("loss.png"),
            "Planner updates on frozen codes",
            "update",
            "loss",
            Chart::Lines(&s),
            [720, 420],
        )?;
    }
    Ok(report)
}

impl ProbeReport {
    pub fn markdown(&self) -> String {
        let row = |name: &str, s: &PlanStats| {
            let loss = if s.diffusion_loss.is_finite() { format!("{:.4}", s.diffusion_loss) } else { "–".into() };
            let cells = |s: &PlanStats| {
                format!(
                    "{:.3} | {:.3} | {:.1} % | {:.1} % | {:+.2} | {:.2} |",
                    s.aligned,
                    s.nearest,
                    100.0 * s.within_delta,
                    100.0 * s.within_delta_moving,
                    s.goal_row_bias,
                    s.goal_row_error
                )
            };
            let mut r = format!("| {name} | {loss} | {} \n", cells(s));
            if let Some(e) = s.length_error {
                r += &format!("| {name}: its length head's abs(k̂ − k) = {e:.2} rows | | | | | | | |\n");
            }
            if let Some(g) = &s.given_delta {
                let told = if self.length_condition { "length k" } else { "Δ" };
                r += &format!("| {name}, told the true {told} | | {} \n", cells(g));
            }
            r
        };
        let mut m = format!(
            "# Planner probe: {}\n\n{} held-out sequences (validation episodes{}); encoders frozen. True spacing \
             ‖g_(k+1) − g_k‖² = {:.3}; δ = {}. Goal row: k̂ − k, where k is the first row of a sequence at its \
             goal and k̂ the first planned row within half the spacing of g_goal.\n\n| planner | diffusion loss | \
             ‖ĝ_k − g_k‖² | nearest ‖ĝ_k − g_j‖² | within δ | within δ before the goal row | goal row k̂ − k | abs(k̂ − k) \
             |\n|---|---|---|---|---|---|---|---|\n",
            self.run,
            self.sequences,
            if self.goal_padded { ", padded to their goal" } else { "" },
            self.spacing,
            self.delta
        );
        m += &row("straight line g_0 → g_goal (renormalised)", &self.straight_line);
        let name = if self.fresh {
            format!(
                "fresh U-Net (dim {} × {:?}, latent scale {}, {} prediction, {:?} condition{})",
                self.unet_dim,
                self.dim_mults,
                self.latent_scale,
                self.prediction.name(),
                self.condition,
                if self.length_condition { ", length-conditioned" } else { "" }
            )
        } else {
            "the run's planner".into()
        };
        m += &row(&name, &self.before);
        if let Some(a) = &self.after {
            let name = format!(
                "after {} updates (lr {}, batch {}, {:.3} s each)",
                self.steps, self.lr, self.batch, self.update_s
            );
            m += &row(&name, a);
        }
        if let (Some(a), Some(b)) = (&self.after_ema, self.ema) {
            m += &row(&format!("their moving average (β = {b})"), a);
        }
        let levels =
            |s: &PlanStats| s.loss_by_level.iter().map(|(n, l)| format!("n = {n}: {l:.4}")).collect::<Vec<_>>();
        m += &format!("\nDiffusion loss at fixed steps, {}: {}.\n", name, levels(&self.before).join(", "));
        if let Some(a) = &self.after {
            m += &format!("After the updates: {}.\n", levels(a).join(", "));
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_distances_of_the_true_and_of_shifted_milestones() {
        // Two sequences of H = 4 one-dimensional codes 0, 1, 2, 3 and 10, 11, 12, 13.
        let g: Vec<f32> = vec![0., 1., 2., 3., 10., 11., 12., 13.];
        let exact: Vec<f32> = vec![1., 2., 11., 12.];
        let p = plan_distances(&exact, &g, &[3, 3], 4, 1, 0.1);
        assert_eq!((p.aligned, p.nearest, p.within, p.within_moving), (0.0, 0.0, 1.0, 1.0));
        // Each planned milestone one step late: aligned distance 1 (0.25 for the shifted half),
        // nearest 0 for the rows that land on another interior milestone.
        let late: Vec<f32> = vec![2., 2.5, 12., 12.5];
        let p = plan_distances(&late, &g, &[3, 2], 4, 1, 0.1);
        assert!((p.aligned - (1.0 + 0.25 + 1.0 + 0.25) / 4.0).abs() < 1e-9);
        assert!((p.nearest - (0.0 + 0.25 + 0.0 + 0.25) / 4.0).abs() < 1e-9);
        assert_eq!(p.within, 0.0);
        // Only rows before the goal row count as moving: 2 of the first sequence, 1 of the second.
        let q = plan_distances(&[1., 9., 11., 0.], &g, &[3, 2], 4, 1, 0.1);
        assert!((q.within - 0.5).abs() < 1e-9 && (q.within_moving - 2.0 / 3.0).abs() < 1e-9);
    }
}
