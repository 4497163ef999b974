//! `dtamp bench nn`: wall-clock cost of DTAMP and LMP updates, planning (DDPM-N vs DDIM-k) and one
//! control step (encode + actor + skill-decoder step), on synthetic inputs, printed as Markdown
//! next to the authors' PyTorch numbers on the same 2-core CPU (from the issue) and, with
//! `--torch`, next to our PyTorch re-implementations (`tools/bench/*.py`) run here at the same
//! configuration, whose parameter counts are checked against ours.

use crate::data::batch::{dtamp_tensors, lmp_tensors, play_data, sampler_config};
use crate::data::sampler::{ActionSource, PlayData, Prefetcher, Sampler, SkillTable};
use crate::data::store::Dataset;
use crate::nn::config::{NegativeMode, NnConfig, ObsMode, Prediction, SamplerKind};
use crate::nn::device::{DeviceSpec, cpu_threads, set_cpu_threads, with_cpu_threads};
use crate::nn::dtamp::{Dtamp, DtampBatch, dtamp_trainer};
use crate::nn::models::lmp::{Lmp, LmpBatch, lmp_trainer};
use crate::nn::models::perception::Obs;
use crate::nn::rng::{Noise, gaussian_like};
use anyhow::{Context, Result};
use burn::module::Module;
use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

#[derive(clap::Args, Debug, Clone)]
pub struct NnBenchArgs {
    /// Device: cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Our CPU config (default: the embedded configs/nn/cpu.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The authors' reduced config, compared with their numbers (default: the embedded
    /// configs/nn/reduced.toml).
    #[arg(long)]
    pub reduced_config: Option<PathBuf>,
    /// Paper-size config (default: the embedded configs/nn/paper.toml).
    #[arg(long)]
    pub paper_config: Option<PathBuf>,
    /// Timed updates at the CPU and reduced configs (after one untimed warm-up).
    #[arg(long, default_value_t = 5)]
    pub updates: usize,
    /// Timed updates at paper size.
    #[arg(long, default_value_t = 2)]
    pub paper_updates: usize,
    /// DDIM step counts k to time against DDPM-N.
    #[arg(long, value_delimiter = ',', default_value = "10,20")]
    pub ddim_steps: Vec<usize>,
    /// Timed control steps.
    #[arg(long, default_value_t = 100)]
    pub control_steps: usize,
    /// Rollouts per control step in the batched control-step rows (the CPU default's eval.batch).
    #[arg(long, default_value_t = 16)]
    pub control_batch: usize,
    /// libtorch CPU threads (default: libtorch's own choice).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Skip the (slow) paper-size rows.
    #[arg(long)]
    pub skip_paper: bool,
    /// Also time the PyTorch re-implementations of the DTAMP and LMP updates and of DDPM planning
    /// (tools/bench/*.py, with `--python`) at the reduced and paper configs.
    #[arg(long)]
    pub torch: bool,
    /// The Python with PyTorch for `--torch` (tools/setup_torch.sh installs one here).
    #[arg(long, default_value = ".native/venv/bin/python")]
    pub python: PathBuf,
    /// A collected dataset (e.g. calvin_data/default): also time the LMP and DTAMP updates with
    /// their data, i.e. batches from the training sampler with augmentation on its prefetch thread,
    /// at every config whose image size matches; with `--torch`, beside PyTorch's update after the
    /// reference's torchvision augmentation of the same batch (needs torchvision).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
}

/// Batches the data-included rows keep ready (the CPU default's `train.prefetch`).
const PREFETCH: usize = 3;
const DATA_NOTE: &str = "sampled from --dataset, augmented on the prefetch thread";

/// `--dataset`'s training episodes, loaded once for every config, and their image size.
struct BenchData {
    size: usize,
    data: Arc<PlayData>,
}

/// One measured row.
#[derive(Debug, Clone)]
pub struct BenchRow {
    pub what: String,
    pub config: String,
    /// Mean wall-clock milliseconds per call.
    pub ours_ms: f64,
    /// The authors' PyTorch number on this CPU, when the issue lists one.
    pub authors_ms: Option<f64>,
    /// Our PyTorch re-implementation of the same work at the same config, run here (`--torch`).
    pub torch_ms: Option<f64>,
}

#[derive(Debug, Clone)]
pub struct BenchReport {
    pub device: String,
    pub threads: usize,
    /// `OMP_WAIT_POLICY` as seen by this process (PASSIVE avoids spin stalls on shared cores).
    pub omp_wait_policy: String,
    pub rows: Vec<BenchRow>,
}

/// Mean milliseconds of `f` over `n` calls after one untimed warm-up call.
fn time_ms(n: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let t0 = Instant::now();
    for _ in 0..n.max(1) {
        f()?;
    }
    Ok(t0.elapsed().as_secs_f64() * 1e3 / n.max(1) as f64)
}

fn random_obs(cfg: &NnConfig, b: usize, t: usize, device: &Device, r: &mut ChaCha8Rng) -> Obs {
    match cfg.obs {
        ObsMode::Rgb => Obs::Rgb(gaussian_like([b, t, 3, cfg.image_size, cfg.image_size], device, r).clamp(-1.0, 1.0)),
        ObsMode::State => Obs::State(gaussian_like([b, t, cfg.state_dim], device, r).clamp(-1.0, 1.0)),
    }
}

fn dtamp_batch(cfg: &NnConfig, device: &Device, r: &mut ChaCha8Rng) -> DtampBatch {
    let (b, h) = (cfg.dtamp.batch_size, cfg.diffusion.horizon);
    let delta: Vec<f32> = (0..b).map(|_| r.random_range(0.5..=1.0)).collect();
    DtampBatch {
        obs: random_obs(cfg, b, h, device, r),
        target: None,
        actions: gaussian_like([b, h, cfg.actor.act_dim], device, r).tanh(),
        delta: Some(Tensor::from_data(TensorData::new(delta, [b]), device)),
    }
}

fn lmp_batch(cfg: &NnConfig, device: &Device, r: &mut ChaCha8Rng) -> LmpBatch {
    let (b, t) = (cfg.lmp.batch_size, cfg.lmp.window);
    LmpBatch {
        obs: random_obs(cfg, b, t, device, r),
        actions: gaussian_like([b, t, cfg.lmp.action_dim], device, r).tanh(),
        goal: random_obs(cfg, b, 1, device, r),
        proprio: cfg.skill_decoder_proprio().then(|| gaussian_like([b, t, cfg.proprio_dim], device, r).tanh()),
        mask: None,
    }
}

/// The table's name of a config: the file given on the command line, else the shipped one's name.
pub fn config_label(given: Option<&std::path::Path>, shipped: &str) -> String {
    given.map_or_else(|| shipped.to_string(), |p| p.display().to_string())
}

/// The authors' numbers (measured at the shipped reduced and paper configs) only for the shipped
/// config: a config given on the command line is not set against them.
pub fn authors_for(given: Option<&std::path::Path>, theirs: [Option<f64>; 4]) -> [Option<f64>; 4] {
    if given.is_some() { [None; 4] } else { theirs }
}

/// Measures one config; `label` names it in the table; `authors` holds the numbers
/// (DTAMP update, LMP update, DDPM planning, control step) in ms.
fn bench_config(
    cfg: &NnConfig,
    label: &str,
    spec: &DeviceSpec,
    updates: usize,
    args: &NnBenchArgs,
    authors: [Option<f64>; 4],
    dataset: Option<&BenchData>,
) -> Result<Vec<BenchRow>> {
    let data = match dataset {
        Some(d) if cfg.obs == ObsMode::Rgb && d.size == cfg.image_size => Some(Arc::clone(&d.data)),
        Some(d) => {
            eprintln!("[bench nn] {label}: no data-included rows (--dataset has {} px images)", d.size);
            None
        }
        None => None,
    };
    let mut rows = vec![];
    let mut row = |what: String, ours_ms: f64, authors_ms: Option<f64>| {
        eprintln!("[bench nn] {label}: {what}: {ours_ms:.1} ms");
        rows.push(BenchRow { what, config: label.to_string(), ours_ms, authors_ms, torch_ms: None });
    };
    let mut r = ChaCha8Rng::seed_from_u64(0);
    let train = spec.autodiff();

    let batch = dtamp_batch(cfg, &train, &mut r);
    let dtamp_params = Dtamp::new(cfg, &train).num_params();
    let mut trainer = dtamp_trainer(Dtamp::new(cfg, &train));
    let ms = time_ms(updates, || trainer.step(&batch, &mut r).map(|_| ()))?;
    let (b, h) = (cfg.dtamp.batch_size, cfg.diffusion.horizon);
    row(format!("DTAMP update (batch {b}×{h})"), ms, authors[0]);
    let dtamp = trainer.model.valid();
    drop(trainer);
    if let Some(data) = &data {
        // Skill targets cost the same whatever their values: a zero table stands for the labels.
        let sc = sampler_config(cfg, b);
        let skills = SkillTable::zeros(data.frames(), sc.lmp_min_len, sc.lmp_max_len, cfg.actor.act_dim);
        let source = if cfg.actor.act_dim == 7 { ActionSource::Raw } else { ActionSource::Skills(Arc::new(skills)) };
        let mut sampler = Sampler::new(Arc::clone(data), sc, 0)?;
        let src = source.clone();
        let mut pf = Prefetcher::new(PREFETCH, move || sampler.next_dtamp(&src));
        let mut trainer = dtamp_trainer(Dtamp::new(cfg, &train));
        let ms = time_ms(updates, || trainer.step(&dtamp_tensors(pf.next_batch(), cfg, &train), &mut r).map(|_| ()))?;
        row(format!("DTAMP update, data included ({DATA_NOTE})"), ms, None);
        drop((pf, trainer));
        let mut sampler = Sampler::new(Arc::clone(data), sc, 1)?;
        let ms = time_ms(updates, || {
            let _batch = sampler.next_dtamp(&source);
            Ok(())
        })?;
        row("… its data alone: one DTAMP batch sampled and augmented (rayon, no update running)".into(), ms, None);
    }

    let batch = lmp_batch(cfg, &train, &mut r);
    let lmp_params = Lmp::new(cfg, &train).num_params();
    let mut trainer = lmp_trainer(Lmp::new(cfg, &train), cfg.dtamp.adam_eps);
    let ms = time_ms(updates, || trainer.step(&batch, &mut r).map(|_| ()))?;
    let l = &cfg.lmp;
    row(format!("LMP update (batch {}×{}, decoder GRU {})", l.batch_size, l.window, l.decoder_hidden), ms, authors[1]);
    let lmp = trainer.model.valid();
    drop(trainer);
    let mut trainer = lmp_trainer(Lmp::new(cfg, &train), cfg.dtamp.adam_eps).with_burn_adam(cfg.dtamp.adam_eps);
    let burn_ms = time_ms(updates, || trainer.step(&batch, &mut r).map(|_| ()))?;
    row(format!("… the same with Burn's Adam instead of nn::adam ({:+.0} ms)", burn_ms - ms), burn_ms, None);
    drop(trainer);
    if let Some(data) = &data {
        let sc = sampler_config(cfg, l.batch_size);
        let mut sampler = Sampler::new(Arc::clone(data), sc, 0)?;
        let mut pf = Prefetcher::new(PREFETCH, move || sampler.next_lmp());
        let mut trainer = lmp_trainer(Lmp::new(cfg, &train), cfg.dtamp.adam_eps);
        let data_ms =
            time_ms(updates, || trainer.step(&lmp_tensors(pf.next_batch(), cfg, &train), &mut r).map(|_| ()))?;
        row(format!("LMP update, data included ({DATA_NOTE})"), data_ms, None);
        drop((pf, trainer));
        let mut sampler = Sampler::new(Arc::clone(data), sc, 1)?;
        let data_ms = time_ms(updates, || {
            let _batch = sampler.next_lmp();
            Ok(())
        })?;
        row("… its data alone: one LMP batch sampled and augmented (rayon, no update running)".into(), data_ms, None);
    }

    let device = spec.device();
    let frames = random_obs(cfg, 2, 1, &device, &mut r);
    let g = dtamp.plan_rows(&frames).squeeze_dim::<2>(1);
    let (g0, g1) = (g.clone().narrow(0, 0, 1), g.narrow(0, 1, 1));
    let n = cfg.diffusion.steps;
    let mut opts = cfg.planner.clone();
    opts.sampler = SamplerKind::Ddpm;
    opts.guidance = false;
    let ddpm = time_ms(1, || {
        dtamp.plan(g0.clone(), g1.clone(), &opts, &mut Noise::Shared(&mut r)).map(|p| drop(p.into_data()))
    })?;
    row(format!("plan DDPM-{n} (U-Net dim {})", cfg.unet.dim), ddpm, authors[2]);
    for &k in &args.ddim_steps {
        opts.sampler = SamplerKind::Ddim;
        opts.ddim_steps = k.clamp(1, n);
        let ms = time_ms(3, || {
            dtamp.plan(g0.clone(), g1.clone(), &opts, &mut Noise::Shared(&mut r)).map(|p| drop(p.into_data()))
        })?;
        row(format!("plan DDIM-{k} ({:.0}× faster than DDPM-{n})", ddpm / ms), ms, None);
    }
    if cfg.unet.delta_condition {
        opts.sampler = SamplerKind::Ddim;
        opts.ddim_steps = args.ddim_steps.first().copied().unwrap_or(10).clamp(1, n);
        opts.guidance = true;
        let ms = time_ms(3, || {
            dtamp.plan(g0.clone(), g1.clone(), &opts, &mut Noise::Shared(&mut r)).map(|p| drop(p.into_data()))
        })?;
        row(format!("plan DDIM-{} with Δ guidance", opts.ddim_steps), ms, None);
    }

    // One control step for a batch of rollouts (evaluation runs `eval.batch` in lockstep), on
    // libtorch's current thread count and on one thread (the evaluation default, `eval.torch_threads`).
    let milestone = g0.clone();
    let threads = cpu_threads();
    let batches = if args.control_batch > 1 { vec![1, args.control_batch] } else { vec![1] };
    for batch in batches {
        let frame = random_obs(cfg, batch, 1, &device, &mut r);
        let milestone = milestone.clone().repeat_dim(0, batch);
        let mut counts = vec![threads];
        if threads > 1 {
            counts.push(1);
        }
        for n in counts {
            let ms = with_cpu_threads(n, || {
                time_control(&dtamp, &lmp, &frame, &milestone, cfg.lmp.window, args.control_steps)
            })?;
            let label = if batch == 1 { String::new() } else { format!(", batch {batch}") };
            // The authors' number is for one rollout on the machine's threads.
            let authors_ms = (batch == 1 && n == threads).then_some(authors[3]).flatten();
            row(format!("control step (encode + actor + skill-decoder step{label}, {n} thread(s))"), ms, authors_ms);
        }
    }
    if args.torch {
        let l = &cfg.lmp;
        let threads = cpu_threads().to_string();
        let flags = vec![
            ("--layers", l.recognition_layers.to_string()),
            ("--hidden", l.recognition_hidden.to_string()),
            ("--dec-hidden", l.decoder_hidden.to_string()),
            ("--batch", l.batch_size.to_string()),
            ("--window", l.window.to_string()),
            ("--image", cfg.image_size.to_string()),
            ("--threads", threads.clone()),
            ("--updates", updates.to_string()),
        ];
        let (ms, n) = run_torch(args, "torch_lmp_update.py", &flags)?;
        check_params("LMP", n, lmp_params)?;
        set_torch(&mut rows, "LMP update (", ms);
        if data.is_some() {
            match run_torch(args, "torch_lmp_update.py", &[flags, vec![("--augment", String::new())]].concat()) {
                Ok((ms, _)) => set_torch(&mut rows, "LMP update, data included", ms),
                Err(e) => eprintln!("[bench nn] {label}: no PyTorch time with augmentation: {e:#}"),
            }
        }
        let mults: Vec<String> = cfg.unet.dim_mults.iter().map(|m| m.to_string()).collect();
        match torch_dtamp_flags(cfg, &mults, &threads, updates) {
            Some(flags) => {
                let (ms, n) = run_torch(args, "torch_dtamp_update.py", &flags)?;
                check_params("DTAMP", n, dtamp_params)?;
                set_torch(&mut rows, "DTAMP update (", ms);
                if data.is_some() {
                    match run_torch(
                        args,
                        "torch_dtamp_update.py",
                        &[flags, vec![("--augment", String::new())]].concat(),
                    ) {
                        Ok((ms, _)) => set_torch(&mut rows, "DTAMP update, data included", ms),
                        Err(e) => eprintln!("[bench nn] {label}: no PyTorch DTAMP time with augmentation: {e:#}"),
                    }
                }
            }
            None => eprintln!(
                "[bench nn] {label}: no PyTorch DTAMP update (torch_dtamp_update.py covers rgb configs with one \
                 width for perception, encoders, actor and critics, 4 critic heads, 32-d halves, no Δ condition)"
            ),
        }
        let (ms, n) = run_torch(
            args,
            "torch_ddpm_plan.py",
            &[
                ("--dim", cfg.unet.dim.to_string()),
                ("--mults", mults.join(",")),
                ("--goal-dim", cfg.goal_dim.to_string()),
                ("--horizon", cfg.diffusion.horizon.to_string()),
                ("--steps", cfg.diffusion.steps.to_string()),
                ("--threads", threads),
                ("--plans", "1".into()),
            ],
        )?;
        if !cfg.unet.delta_condition {
            check_params("U-Net", n, dtamp.planner.unet.num_params())?;
        }
        set_torch(&mut rows, "plan DDPM", ms);
    }
    Ok(rows)
}

/// Mean ms of one control step (DTAMP encode + actor, then one skill-decoder GRU step, whose
/// state restarts every `lmp.window` steps as in the agent) for the batch in `frame`.
fn time_control(
    dtamp: &Dtamp,
    lmp: &Lmp,
    frame: &Obs,
    milestone: &Tensor<2>,
    window: usize,
    steps: usize,
) -> Result<f64> {
    let mut state = None;
    let mut t = 0usize;
    let [b, _] = frame.batch_time();
    let proprio = lmp.decoder.uses_proprio().then(|| Tensor::zeros([b, 1, lmp.decoder.proprio_dim()], &frame.device()));
    time_ms(steps, || {
        let (_g, z) = dtamp.control(frame, milestone.clone());
        if t.is_multiple_of(window) {
            state = None;
        }
        let (action, s) = lmp.decoder.step(frame, proprio.as_ref(), z, state.as_ref());
        state = Some(s);
        t += 1;
        drop(action.into_data());
        Ok(())
    })
}

/// `tools/bench/torch_dtamp_update.py`'s flags for `cfg`, or `None` where the script cannot build
/// the same network (it has one hidden width and the reference's fixed shapes elsewhere).
fn torch_dtamp_flags(
    cfg: &NnConfig,
    mults: &[String],
    threads: &str,
    updates: usize,
) -> Option<Vec<(&'static str, String)>> {
    let h = cfg.perception.hidden;
    let same_width = [&cfg.encoder.hidden, &cfg.actor.hidden, &cfg.critic.hidden].iter().all(|v| **v == [h, h]);
    let fits = cfg.obs == ObsMode::Rgb
        && same_width
        && cfg.actor.layer_norm
        && cfg.critic.layer_norm
        && cfg.critic.n_critics == 4
        && cfg.perception.out_dim == 32
        && cfg.goal_dim == 64
        && !cfg.unet.delta_condition
        && cfg.diffusion.prediction == Prediction::Epsilon
        && cfg.dtamp.negatives == NegativeMode::Nearest
        && cfg.dtamp.gcil
        && cfg.unet.kernel == 5
        && cfg.unet.groups == 8;
    let list = |v: &[usize]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(",");
    let (p, d) = (&cfg.perception, &cfg.decoder);
    fits.then(|| {
        vec![
            ("--image", cfg.image_size.to_string()),
            ("--channels", list(&p.channels)),
            ("--kernels", list(&p.kernels)),
            ("--strides", list(&p.strides)),
            ("--hidden", h.to_string()),
            ("--act-dim", cfg.actor.act_dim.to_string()),
            ("--dec-fc", d.fc_dim.to_string()),
            ("--dec-channels", list(&d.channels)),
            ("--dec-kernels", list(&d.kernels)),
            ("--dec-strides", list(&d.strides)),
            ("--dim", cfg.unet.dim.to_string()),
            ("--mults", mults.join(",")),
            ("--steps", cfg.diffusion.steps.to_string()),
            ("--batch", cfg.dtamp.batch_size.to_string()),
            ("--horizon", cfg.diffusion.horizon.to_string()),
            ("--rl-coeff", cfg.dtamp.rl_coeff.to_string()),
            ("--threads", threads.to_string()),
            ("--updates", updates.to_string()),
        ]
    })
}

/// Puts a PyTorch time beside our row whose measurement starts with `what`.
fn set_torch(rows: &mut [BenchRow], what: &str, ms: f64) {
    if let Some(r) = rows.iter_mut().find(|r| r.what.starts_with(what)) {
        r.torch_ms = Some(ms);
    }
}

/// Runs `tools/bench/<script>` and reads its "…: X ms (… N parameters …)" line.
fn run_torch(args: &NnBenchArgs, script: &str, flags: &[(&str, String)]) -> Result<(f64, usize)> {
    let path = PathBuf::from("tools/bench").join(script);
    let mut cmd = std::process::Command::new(&args.python);
    cmd.arg(&path).env("OMP_WAIT_POLICY", "PASSIVE");
    for (k, v) in flags {
        cmd.arg(k);
        if !v.is_empty() {
            cmd.arg(v);
        }
    }
    let out = cmd.output().with_context(|| {
        format!(
            "running {} {} (install PyTorch with tools/setup_torch.sh, or pass --python)",
            args.python.display(),
            path.display()
        )
    })?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        anyhow::bail!("{} failed ({}): {}", path.display(), out.status, String::from_utf8_lossy(&out.stderr));
    }
    let line = stdout.lines().last().unwrap_or_default();
    eprintln!("[bench nn] {line}");
    parse_torch_line(line)
        .with_context(|| format!("{}: no \"X ms … N parameters\" in its output `{line}`", path.display()))
}

/// (ms, parameters) from a script's "…: X ms (… N parameters …)" line.
fn parse_torch_line(line: &str) -> Option<(f64, usize)> {
    let number_before = |tag: &str| -> Option<f64> {
        let end = line.find(tag)?;
        line[..end].trim_end().rsplit([' ', '(', ':']).next()?.parse().ok()
    };
    Some((number_before(" ms")?, number_before(" parameters")? as usize))
}

/// The PyTorch re-implementation must be the same network: equal parameter counts.
fn check_params(what: &str, torch: usize, ours: usize) -> Result<()> {
    if torch != ours {
        anyhow::bail!("{what}: the PyTorch re-implementation has {torch} parameters, ours {ours}: not the same config");
    }
    Ok(())
}

/// Runs the benchmark; see [`NnBenchArgs`].
pub fn run(args: &NnBenchArgs) -> Result<BenchReport> {
    let spec: DeviceSpec = args.device.parse()?;
    spec.check()?;
    for (flag, v) in
        [("--updates", args.updates), ("--control-steps", args.control_steps), ("--control-batch", args.control_batch)]
    {
        if v == 0 {
            anyhow::bail!("bench nn {flag} 0: nothing to time (need ≥ 1)");
        }
    }
    if args.ddim_steps.contains(&0) {
        anyhow::bail!("bench nn --ddim-steps {:?}: every DDIM step count must be ≥ 1", args.ddim_steps);
    }
    if let Some(n) = args.threads {
        set_cpu_threads(n);
    }
    let load = |p: &Option<PathBuf>, default: fn() -> NnConfig| match p {
        Some(p) => NnConfig::load(p).with_context(|| format!("loading {}", p.display())),
        None => Ok(default()),
    };
    let cpu_cfg = load(&args.config, NnConfig::cpu)?;
    let cpu_args = NnBenchArgs { torch: false, ..args.clone() };
    let dataset = match &args.dataset {
        Some(dir) => {
            let ds = Dataset::open(dir)?;
            let data = Arc::new(play_data(dir, &ds, false)?);
            Some(BenchData { size: ds.meta.static_size as usize, data })
        }
        None => None,
    };
    let dataset = dataset.as_ref();
    let label = |p: &Option<PathBuf>, shipped: &str| config_label(p.as_deref(), shipped);
    let authors = |p: &Option<PathBuf>, theirs: [Option<f64>; 4]| authors_for(p.as_deref(), theirs);
    let mut rows =
        bench_config(&cpu_cfg, &label(&args.config, "cpu.toml"), &spec, args.updates, &cpu_args, [None; 4], dataset)?;
    rows.extend(bench_config(
        &load(&args.reduced_config, NnConfig::reduced)?,
        &label(&args.reduced_config, "reduced.toml"),
        &spec,
        args.updates,
        args,
        authors(&args.reduced_config, [Some(1180.0), Some(270.0), Some(1800.0), Some(4.3)]),
        dataset,
    )?);
    if !args.skip_paper {
        let paper_cfg = load(&args.paper_config, NnConfig::paper)?;
        rows.extend(bench_config(
            &paper_cfg,
            &label(&args.paper_config, "paper.toml"),
            &spec,
            args.paper_updates,
            args,
            authors(&args.paper_config, [Some(7200.0), Some(4100.0), Some(16000.0), Some(13.5)]),
            dataset,
        )?);
    }
    let omp_wait_policy = std::env::var("OMP_WAIT_POLICY").unwrap_or_else(|_| "unset".into());
    Ok(BenchReport { device: args.device.clone(), threads: cpu_threads(), omp_wait_policy, rows })
}

/// The report as a Markdown table.
pub fn markdown(report: &BenchReport) -> String {
    let mut s = format!(
        "Neural-module timings, device `{}`, {} libtorch thread(s), OMP_WAIT_POLICY {}; mean wall-clock ms per call.\n\n",
        report.device, report.threads, report.omp_wait_policy
    );
    s.push_str(
        "| config | measurement | ours (ms) | PyTorch here, same config (ms) | speed-up | authors' PyTorch (ms) | speed-up |\n\
         |---|---|---:|---:|---:|---:|---:|\n",
    );
    let cell = |theirs: Option<f64>, ours: f64| match theirs {
        Some(t) => (format!("{t:.1}"), format!("{:.2}×", t / ours)),
        None => ("–".into(), "–".into()),
    };
    for r in &report.rows {
        let (torch, torch_x) = cell(r.torch_ms, r.ours_ms);
        let (authors, authors_x) = cell(r.authors_ms, r.ours_ms);
        s.push_str(&format!(
            "| {} | {} | {:.1} | {torch} | {torch_x} | {authors} | {authors_x} |\n",
            r.config, r.what, r.ours_ms
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_given_on_the_command_line_is_named_by_its_file_and_not_set_against_the_authors() {
        let theirs = [Some(1180.0), Some(270.0), Some(1800.0), Some(4.3)];
        assert_eq!(config_label(None, "reduced.toml"), "reduced.toml");
        assert_eq!(authors_for(None, theirs), theirs);
        let mine = std::path::Path::new("configs/nn/state.toml");
        assert_eq!(config_label(Some(mine), "reduced.toml"), "configs/nn/state.toml");
        assert_eq!(authors_for(Some(mine), theirs), [None; 4]);
    }

    #[test]
    fn reads_the_pytorch_scripts_lines() {
        let lmp = "PyTorch 2.9.0+cu128 LMP update: 464.5 ms (recognition 4 layers × 256, decoder 256, batch 16×16, \
                   64 px, 2 threads, 5484885 parameters)";
        assert_eq!(parse_torch_line(lmp), Some((464.5, 5_484_885)));
        let ddpm = "PyTorch 2.9.0+cu128 DDPM-300 plan: 2553.5 ms (U-Net dim 32, 1010624 parameters, 2 threads)";
        assert_eq!(parse_torch_line(ddpm), Some((2553.5, 1_010_624)));
        assert_eq!(parse_torch_line("Traceback (most recent call last):"), None);
        let dtamp = "PyTorch 2.9.0+cu128 DTAMP update: 4954.1 ms (batch 32×16, 128 px, U-Net dim 128, 2 threads, \
                     69737415 parameters, BC-only actor (warm-up))";
        assert_eq!(parse_torch_line(dtamp), Some((4954.1, 69_737_415)));
    }

    #[test]
    fn the_pytorch_dtamp_script_gets_every_size_of_a_config_it_can_build() {
        let paper = NnConfig::paper();
        let mults = ["1".to_string(), "2".into(), "4".into(), "8".into()];
        let flags = torch_dtamp_flags(&paper, &mults, "2", 1).expect("the paper config fits the script");
        let get = |k: &str| flags.iter().find(|(f, _)| *f == k).map(|(_, v)| v.as_str());
        assert_eq!(get("--image"), Some("128"));
        assert_eq!(get("--hidden"), Some("512"));
        assert_eq!(get("--dec-channels"), Some("128,64,32,16,3"));
        assert_eq!(get("--mults"), Some("1,2,4,8"));
        assert_eq!(get("--batch"), Some("32"));
        assert!(torch_dtamp_flags(&NnConfig::reduced(), &mults, "2", 1).is_some());
        // Different widths per network, or the Δ-conditioned U-Net, are not what the script builds.
        let mut wide_actor = NnConfig::paper();
        wide_actor.actor.hidden = vec![1024, 1024];
        assert!(torch_dtamp_flags(&wide_actor, &mults, "2", 1).is_none());
        let mut delta = NnConfig::paper();
        delta.unet.delta_condition = true;
        assert!(torch_dtamp_flags(&delta, &mults, "2", 1).is_none());
    }
}
