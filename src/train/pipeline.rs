//! `calvin-train`'s training: play data (collected if missing) → Play-LMP pretraining → skill
//! labelling → DTAMP unified training → planner-only updates, with checkpoints, `--resume`, metrics
//! and loss curves (the command layer then evaluates the run).
//! `train.method` picks the stages: DTAMP−LMP and GCBC skip Play-LMP and train on raw actions
//! (GCBC with the behaviour-cloning loss only), Play-LMP stops after its pretraining, the
//! −Recon / −GCIL ablations change the DTAMP objective ([`Method::networks`]).
//!
//! (Design notes: docs/design.md, "Module notes", `train/pipeline.rs`.)

use super::checkpoint;
use super::metrics::{MetricsLog, StagePast, TIME_KEY, plot_losses};
use super::timing::{Part, Timing};
use crate::config::{Config, Method};
use crate::data::augment::AugmentConfig;
use crate::data::batch::{dtamp_tensors, lmp_tensors, obs_tensor, open_play_data, sampler_config};
use crate::data::sampler::{ActionSource, PlayData, Prefetcher, Sampler, SamplerConfig, SkillTable};
use crate::data::store::{Dataset, META_FILE};
use crate::nn::config::{NnConfig, ObsMode};
use crate::nn::device::with_cpu_threads;
use crate::nn::diffusion::planner::Planner;
use crate::nn::dtamp::{Dtamp, dtamp_trainer};
use crate::nn::ema::Ema;
use crate::nn::models::lmp::{Lmp, lmp_trainer};
use crate::nn::trainer::{LossValues, Trainer};
use crate::run::{RunDir, Stage};
use crate::train::codes::{Codes, planner_update};
use anyhow::{Context, Result, bail};
use burn::module::Module;
use burn::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// Options from the command line.
#[derive(Debug, Clone)]
pub struct TrainOpts {
    /// Runs folder; the run goes to `out/<train.run>`.
    pub out: PathBuf,
    pub seed: u64,
    pub device: Device,
    /// Overrides `train.dtamp_steps`.
    pub steps: Option<usize>,
    pub resume: bool,
    /// `--lmp-from`: borrow the finished Play-LMP stage (checkpoint and skill labels) of this run
    /// instead of training it ([`crate::train::borrow`]).
    pub lmp_from: Option<PathBuf>,
    pub show_progress: bool,
    /// Run on the dataset before any training (after collecting it when it was missing): the command
    /// layer checks there what the closing evaluation will need, so a bad `[eval]` fails in seconds.
    pub check_dataset: Option<fn(&Config, &Dataset) -> Result<()>>,
}

/// What a finished run reports.
#[derive(Debug)]
pub struct TrainSummary {
    pub run_dir: PathBuf,
    /// The dataset it trained on (collected when it was missing).
    pub data_dir: PathBuf,
    /// First and last logged total loss of the Play-LMP stage (`None` when the method skips it), over
    /// every segment of a resumed run.
    pub lmp_first_last: Option<(f64, f64)>,
    /// First and last logged total loss of the DTAMP (or GCBC) stage (`None` for Play-LMP).
    pub dtamp_first_last: Option<(f64, f64)>,
    /// First and last logged diffusion loss of the planner-only stage (`None` when it did not run).
    pub planner_first_last: Option<(f64, f64)>,
    pub wait_fraction: f64,
    /// Seconds per part over every segment (`timing.json`); the evaluation is added by whoever
    /// runs it.
    pub timing: Timing,
}

/// The networks' configuration named by `train.nn`: an embedded one or a TOML file.
pub fn nn_config(cfg: &Config) -> Result<NnConfig> {
    let text = nn_config_text(cfg)?;
    NnConfig::from_toml_str(&text, &format!("train.nn = {:?}", cfg.train.nn)).map_err(anyhow::Error::from)
}

/// The TOML text of `train.nn`: an embedded configuration by name, or the named file. A run keeps a
/// copy (`nn.toml`), so it stays loadable when the embedded defaults change.
pub fn nn_config_text(cfg: &Config) -> Result<String> {
    use crate::nn::config::{CPU_TOML, PAPER_TOML, STATE_TOML, TINY_TOML};
    Ok(match cfg.train.nn.as_str() {
        "cpu" => CPU_TOML.to_string(),
        "paper" => PAPER_TOML.to_string(),
        "tiny" => TINY_TOML.to_string(),
        "state" => STATE_TOML.to_string(),
        path => std::fs::read_to_string(path).with_context(|| format!("train.nn = {path:?}: cannot read the file"))?,
    })
}

fn step_rng(seed: u64, stage: u64, step: usize) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed ^ (stage << 56));
    r.set_stream(step as u64);
    r
}

/// Runs the whole pipeline, its networks on `train.torch_threads` libtorch threads.
pub fn calvin_train(cfg: &Config, opts: &TrainOpts) -> Result<TrainSummary> {
    with_cpu_threads(cfg.train.torch_threads, || train_run(cfg, opts))
}

/// [`calvin_train`] on the current libtorch threads.
fn train_run(cfg: &Config, opts: &TrainOpts) -> Result<TrainSummary> {
    let t = &cfg.train;
    let method = t.method;
    let nn = method.networks(&nn_config(cfg)?);
    let run_dir = opts.out.join(&t.run);
    // One writer per run folder (the lock creates the folder; taken before any check of its contents).
    let _lock = crate::util::lock::FolderLock::acquire(&run_dir, "calvin-train")?;
    if opts.resume {
        super::record::check_resume_seed(&run_dir, opts.seed)?;
        check_resume_networks(&run_dir, cfg)?;
    } else {
        refuse_trained_run(&run_dir)?;
    }
    // A borrowed LMP stage is checked and taken first (before the data loads), when the run has none of
    // its own yet (a resumed run may have it).
    let borrowed = match &opts.lmp_from {
        Some(src) if checkpoint::latest_valid(&RunDir::new(&run_dir).checkpoints(Stage::Lmp), |_| {}).is_none() => {
            if !method.uses_lmp() {
                bail!("--lmp-from: method {} trains no Play-LMP stage", method.name());
            }
            super::borrow::borrow_lmp(src, &run_dir, cfg, opts.seed)?;
            true
        }
        _ => false,
    };
    let mut timing = Timing::open(&run_dir, opts.resume);

    // 1. Data.
    let t0 = Instant::now();
    let data_dir = PathBuf::from(&t.dataset);
    if !data_dir.join(META_FILE).exists() {
        // Checked before collecting: a dataset these networks cannot read is not worth an hour.
        if nn.obs == ObsMode::Rgb && cfg.collect.static_size as usize != nn.image_size {
            bail!(
                "collect.static_size = {} but the networks (train.nn = {:?}) expect image_size = {}: set \
                 [collect] static_size = {} before collecting {}",
                cfg.collect.static_size,
                t.nn,
                nn.image_size,
                nn.image_size,
                data_dir.display()
            );
        }
        let partial = crate::play::collect::check_unfinished(&data_dir)?;
        println!(
            "no dataset in {}: collecting {} + {} validation frames",
            data_dir.display(),
            cfg.collect.frames,
            cfg.collect.validation_frames
        );
        crate::play::collect::collect(
            cfg,
            &data_dir,
            cfg.collect.frames,
            cfg.collect.workers,
            cfg.collect.seed,
            partial,
            opts.show_progress,
        )?;
    }
    let (ds, data) = open_play_data(&data_dir, &nn, &t.nn)?;
    if let Some(check) = opts.check_dataset {
        check(cfg, &ds).context("checked before training")?;
    }
    if ds.meta.seed != cfg.collect.seed {
        eprintln!(
            "warning: {}: collected with play seed {}, not collect.seed = {}; runs compared with one another need the same dataset",
            data_dir.join(META_FILE).display(),
            ds.meta.seed,
            cfg.collect.seed
        );
    }
    let data = Arc::new(data);
    timing.add(Part::Data, t0.elapsed().as_secs_f64())?;
    let files = RunDir::new(&run_dir);
    std::fs::write(files.config(), cfg.to_toml())?;
    std::fs::write(files.nn_config(), nn_config_text(cfg)?)?;
    // The state normaliser of the training frames (state mode's input scaling, needed to act).
    std::fs::write(files.state_normalizer(), serde_json::to_string(&data.state_normalizer())?)?;
    super::record::write(&run_dir, opts.seed, cfg, opts.lmp_from.as_deref())?;
    let mut metrics = MetricsLog::open(&files.metrics())?;

    // 2. Play-LMP pretraining (a borrowed, finished stage is loaded as a resumed one).
    let resume_lmp = opts.resume || borrowed;
    let lmp = if method.uses_lmp() {
        Some(train_lmp(cfg, &nn, &data, &run_dir, opts, resume_lmp, &mut metrics)?)
    } else {
        None
    };
    let lmp_fl = lmp.as_ref().map(|(_, end)| end.first_last);
    if let Some((_, end)) = &lmp {
        timing.set(Part::Lmp, end.seconds)?;
    }

    // 3. Skill labels (stored with the run, keyed by the LMP checkpoint and dataset that made them).
    let t2 = Instant::now();
    let source = match &lmp {
        Some((lmp, _)) if method.trains_dtamp() => {
            let skills_path = files.skills();
            let (step, ckpt) = crate::run::latest_checkpoint(&run_dir, Stage::Lmp)?;
            let (lo, hi) = label_lengths(&nn);
            let key = super::skill_file::key(&ckpt, step, &ds.meta, lo, hi)?;
            let skills = match super::skill_file::load(&skills_path, data.frames(), &key) {
                Some(s) => s,
                None => {
                    let s = label_skills(lmp, &nn, &data, t.label_batch, opts)?;
                    super::skill_file::save(&skills_path, &s, &key)?;
                    s
                }
            };
            Some(ActionSource::Skills(Arc::new(skills)))
        }
        Some(_) => None,
        None => Some(ActionSource::Raw),
    };
    drop(lmp);
    timing.add(Part::Labels, t2.elapsed().as_secs_f64())?;

    // 4. DTAMP (or GCBC), then 5. the planner alone on the frozen encoders' codes.
    let (dtamp_fl, dtamp) = match source {
        Some(source) => {
            let (dtamp, end, wait) = train_dtamp(cfg, &nn, &data, source, method, &run_dir, opts, &mut metrics)?;
            // The decoder learns only when the reconstruction loss is on (not GCBC, not −Recon).
            if method != Method::Gcbc && nn.dtamp.decoder_coeff > 0.0 {
                reconstruction_grid(&dtamp, &nn, &data, &run_dir.join("reconstructions.png"))?;
            }
            timing.wait_fraction = wait.unwrap_or(timing.wait_fraction);
            timing.set(Part::Dtamp, end.seconds)?;
            (Some(end.first_last), Some(dtamp))
        }
        None => (None, None),
    };
    let planner_fl = match dtamp {
        Some(dtamp) if method != Method::Gcbc && t.planner_steps > 0 => {
            let threads = cfg.train.planner_threads.unwrap_or(cfg.train.torch_threads);
            let end =
                with_cpu_threads(threads, || train_planner(cfg, &nn, &data, dtamp, &run_dir, opts, &mut metrics))?;
            timing.set(Part::Planner, end.seconds)?;
            Some(end.first_last)
        }
        _ => None,
    };
    plot_losses(&files.metrics(), &run_dir)?;

    Ok(TrainSummary {
        run_dir,
        data_dir,
        lmp_first_last: lmp_fl,
        dtamp_first_last: dtamp_fl,
        planner_first_last: planner_fl,
        wait_fraction: timing.wait_fraction,
        timing,
    })
}

/// Refuses `--resume` under other networks than the run's own `nn.toml` (a changed planner scale or
/// learning rate would otherwise continue the checkpoints under another meaning, silently).
fn check_resume_networks(run_dir: &Path, cfg: &Config) -> Result<()> {
    let path = RunDir::new(run_dir).nn_config();
    let Ok(theirs) = std::fs::read_to_string(&path) else { return Ok(()) };
    let differing = super::borrow::differing_tables(&theirs, &nn_config_text(cfg)?)
        .with_context(|| format!("parsing {}", path.display()))?;
    if !differing.is_empty() {
        bail!(
            "{}: --resume with other networks than the run was trained with (train.nn = {:?} differs in [{}]); \
             resume with `train.nn = {:?}`, or start a new run",
            path.display(),
            cfg.train.nn,
            differing.join("], ["),
            path.display().to_string()
        );
    }
    Ok(())
}

/// A fresh (non-`--resume`) run must not start over in a folder that holds checkpoints: its first
/// update would overwrite that run's config and metrics and discard its planner checkpoints.
fn refuse_trained_run(run_dir: &Path) -> Result<()> {
    let stages = RunDir::new(run_dir).checkpoints_root();
    let Ok(entries) = std::fs::read_dir(&stages) else { return Ok(()) };
    let mut trained: Vec<String> = entries
        .flatten()
        .filter(|e| std::fs::read_dir(e.path()).map(|mut d| d.next().is_some()).unwrap_or(false))
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    if trained.is_empty() {
        return Ok(());
    }
    trained.sort();
    bail!(
        "{} already holds a trained run (checkpoints of {}): pass --resume to continue it, or choose another \
         --run name (or delete the folder) to train from scratch",
        run_dir.display(),
        trained.join(", ")
    )
}

fn resume_point<T>(dir: &Path, resume: bool, load: impl FnOnce(&Path) -> Result<T>) -> Result<Option<(usize, T)>> {
    if !resume {
        return Ok(None);
    }
    match checkpoint::latest_valid(dir, |w| eprintln!("warning: {w}")) {
        Some((step, path)) => Ok(Some((step as usize, load(&path)?))),
        None => Ok(None),
    }
}

fn train_lmp(
    cfg: &Config,
    nn: &NnConfig,
    data: &Arc<PlayData>,
    run_dir: &Path,
    opts: &TrainOpts,
    resume: bool,
    metrics: &mut MetricsLog,
) -> Result<(Lmp, StageEnd)> {
    let steps = cfg.train.lmp_steps;
    let dev = opts.device.clone().autodiff();
    let ckpt_dir = RunDir::new(run_dir).checkpoints(Stage::Lmp);
    crate::nn::device::manual_seed(opts.seed ^ 0x1);
    let mut trainer = lmp_trainer(Lmp::new(nn, &dev), nn.dtamp.adam_eps);
    let mut start = 0;
    if let Some((step, tr)) = resume_point(&ckpt_dir, resume, |p| {
        let model = checkpoint::load_model(Lmp::new(nn, &dev), p)?;
        let mut tr = lmp_trainer(model, nn.dtamp.adam_eps).load_optimizer(&p.join("optim.bpk"))?;
        tr.updates = 0;
        Ok(tr)
    })? {
        start = step;
        trainer = tr;
        trainer.updates = step;
    }
    let mut sampler = Sampler::new(Arc::clone(data), sampler_config(nn, nn.lmp.batch_size), opts.seed ^ 0x11)?;
    sampler.counter = start as u64;
    let mut pf = Prefetcher::new(cfg.train.prefetch, move || sampler.next_lmp());
    let mut log = StageLog::new("lmp", steps, start, opts.show_progress, metrics)?;
    for step in start..steps {
        let batch = lmp_tensors(pf.next_batch(), nn, &dev);
        let mut rng = step_rng(opts.seed, 1, step);
        crate::nn::device::manual_seed(rand::Rng::random(&mut step_rng(opts.seed, 3, step)));
        let v = trainer.step(&batch, &mut rng).with_context(|| format!("LMP stage, update {step}"))?;
        log.record(step, &v, &[], &cfg.train, metrics)?;
        if log.checkpoint_due(step, &cfg.train) {
            save_trainer(&ckpt_dir, step, &cfg.train, &trainer)?;
        }
    }
    Ok((trainer.model, log.finish()))
}

/// Every window length ℓ ∈ [8, 16] the DTAMP sampler may ask for, or the skill length alone.
fn label_lengths(nn: &NnConfig) -> (usize, usize) {
    let hi = nn.lmp.window;
    (if nn.dtamp.skill_interval { hi } else { 8.min(hi) }, hi)
}

/// Labels every frame f and length ℓ of `label_lengths` (ℓ < L − f) with the recognition network's
/// posterior mean tanh(μ) of the padded window [f, f + ℓ).
///
/// Each frame is embedded by the recognition perception once (in chunks of `batch` frames); the
/// windows then only run the bidirectional GRU over gathered embeddings. This equals
/// [`Lmp::skill_mean`] on [`Sampler::lmp_windows`] (the test checks it) at about 1/(9 · 16) of
/// the CNN work.
pub fn label_skills(
    lmp: &Lmp,
    nn: &NnConfig,
    data: &Arc<PlayData>,
    batch: usize,
    opts: &TrainOpts,
) -> Result<SkillTable> {
    let (lo, hi) = label_lengths(nn);
    let mut table = SkillTable::zeros(data.frames(), lo, hi, nn.lmp.skill_dim);
    let windows: Vec<(usize, usize)> = data
        .episodes
        .iter()
        .flat_map(|&(start, len)| {
            (0..len).flat_map(move |f| (lo..=hi).filter(move |&l| f + l < len).map(move |l| (start + f, l)))
        })
        .collect();
    let sampler = Sampler::new(Arc::clone(data), sampler_config(nn, batch), 0)?;
    // Inference only: the validation copy runs on the plain device (no autodiff graph is kept).
    let model = lmp.valid();
    let dev = opts.device.clone();
    let batch = batch.max(1);
    let n = data.frames();
    let bar = crate::util::progress_bar((n + windows.len()) as u64, opts.show_progress, "label");
    // 1. e(o_f) for every frame f.
    let mut embedded: Vec<f32> = Vec::new();
    let mut dim = 0;
    for chunk in (0..n).collect::<Vec<_>>().chunks(batch) {
        let obs = obs_tensor(sampler.frame_observations(chunk), chunk.len(), 1, nn, &dev);
        let e = model.recognition.perception.forward(&obs);
        dim = e.dims()[2];
        embedded.extend(e.try_into_vec_as::<f32>().map_err(|e| anyhow::anyhow!("reading embeddings: {e:?}"))?);
        bar.inc(chunk.len() as u64);
    }
    // 2. q(z | window) from the gathered embeddings.
    let mut gathered = Vec::with_capacity(batch * hi * dim);
    for chunk in windows.chunks(batch) {
        let (frames, acts) = sampler.lmp_window_frames(chunk);
        gathered.clear();
        for &f in &frames {
            gathered.extend_from_slice(&embedded[f * dim..(f + 1) * dim]);
        }
        let b = chunk.len();
        let x = Tensor::from_data(TensorData::new(gathered.clone(), [b, hi, dim]), &dev);
        let a = Tensor::from_data(TensorData::new(acts, [b, hi, 7]), &dev);
        let z = model.recognition.forward_embedded(x, a).squashed_mean();
        let z: Vec<f32> = z.try_into_vec_as::<f32>().map_err(|e| anyhow::anyhow!("reading skills: {e:?}"))?;
        let d = z.len() / b;
        for (k, &(f, l)) in chunk.iter().enumerate() {
            table.set(f, l, &z[k * d..(k + 1) * d]);
        }
        bar.inc(b as u64);
    }
    bar.finish_and_clear();
    Ok(table)
}

/// The DTAMP stage (GCBC for `Method::Gcbc`: the same networks and batches, behaviour cloning
/// toward hindsight goals only).
#[allow(clippy::too_many_arguments)]
fn train_dtamp(
    cfg: &Config,
    nn: &NnConfig,
    data: &Arc<PlayData>,
    source: ActionSource,
    method: Method,
    run_dir: &Path,
    opts: &TrainOpts,
    metrics: &mut MetricsLog,
) -> Result<(Dtamp, StageEnd, Option<f64>)> {
    let steps = opts.steps.unwrap_or(cfg.train.dtamp_steps);
    // The warm-up as a share of this stage's updates (`dtamp.warmup_share`), else as configured.
    let nn = &{
        let mut nn = nn.clone();
        nn.dtamp.warmup_updates = nn.dtamp.warmup(cfg.train.dtamp_steps);
        nn
    };
    let dev = opts.device.clone().autodiff();
    let ckpt_dir = RunDir::new(run_dir).checkpoints(Stage::Dtamp);
    crate::nn::device::manual_seed(opts.seed ^ 0x2);
    let mut trainer = dtamp_trainer(Dtamp::new(nn, &dev));
    let mut start = 0;
    if let Some((step, tr)) = resume_point(&ckpt_dir, opts.resume, |p| {
        let model = checkpoint::load_model(Dtamp::new(nn, &dev), p)?;
        dtamp_trainer(model).load_optimizer(&p.join("optim.bpk"))
    })? {
        start = step;
        trainer = tr;
        trainer.updates = step;
    }
    if start < steps {
        // A planner-only stage trained before these updates belongs to other encoders.
        let stale = RunDir::new(run_dir).checkpoints(Stage::Planner);
        if stale.exists() {
            std::fs::remove_dir_all(&stale).with_context(|| format!("removing {}", stale.display()))?;
        }
    }
    let mut sampler = Sampler::new(Arc::clone(data), sampler_config(nn, nn.dtamp.batch_size), opts.seed ^ 0x22)?;
    sampler.counter = start as u64;
    let mut pf = Prefetcher::new(cfg.train.prefetch, move || sampler.next_dtamp(&source));
    let gcbc = method == Method::Gcbc;
    let mut log = StageLog::new(if gcbc { "gcbc" } else { "dtamp" }, steps, start, opts.show_progress, metrics)?;
    for step in start..steps {
        let batch = dtamp_tensors(pf.next_batch(), nn, &dev);
        let mut rng = step_rng(opts.seed, 2, step);
        crate::nn::device::manual_seed(rand::Rng::random(&mut step_rng(opts.seed, 4, step)));
        let v = if gcbc { trainer.step_gcbc(&batch, &mut rng) } else { trainer.step(&batch, &mut rng) }
            .with_context(|| format!("{} stage, update {step}", log.name))?;
        log.record(step, &v, &[("wait_fraction", pf.wait_fraction())], &cfg.train, metrics)?;
        if log.checkpoint_due(step, &cfg.train) {
            save_trainer(&ckpt_dir, step, &cfg.train, &trainer)?;
        }
    }
    // The share of time waiting for batches, when this segment trained.
    let wait = (start < steps).then(|| pf.wait_fraction());
    Ok((trainer.model, log.finish(), wait))
}

/// The planner-only stage (`train.planner_steps`, ours): the DTAMP encoders frozen, every training
/// frame encoded once, then ε_θ alone trained on sequences of those codes (the DTAMP stage's
/// sequence sampler, batch `train.planner_batch`, Adam at `train.planner_lr` on
/// `train.planner_lr_schedule`). Checkpoints go to `checkpoints/planner/` (the U-Net and its
/// optimiser); the agent loads that planner over the DTAMP checkpoint's.
fn train_planner(
    cfg: &Config,
    nn: &NnConfig,
    data: &Arc<PlayData>,
    dtamp: Dtamp,
    run_dir: &Path,
    opts: &TrainOpts,
    metrics: &mut MetricsLog,
) -> Result<StageEnd> {
    let t = &cfg.train;
    let dev = opts.device.clone().autodiff();
    let ckpt_dir = RunDir::new(run_dir).checkpoints(Stage::Planner);
    let sc = SamplerConfig { augment: AugmentConfig::NONE, ..sampler_config(nn, t.planner_batch) };
    let mut sampler = Sampler::new(Arc::clone(data), sc, opts.seed ^ 0x23)?;
    let encoders = dtamp.valid();
    let new_trainer = |p: Planner| Trainer::new(p, t.planner_lr, nn.dtamp.adam_eps, nn.dtamp.grad_clip);
    let mut trainer = new_trainer(dtamp.planner);
    let mut start = 0;
    let mut saved = None;
    if let Some((step, (tr, a))) = resume_point(&ckpt_dir, opts.resume, |p| {
        let model = checkpoint::load_model(Planner::from_config(nn, &dev), p)?;
        let a = checkpoint::load_average(Planner::from_config(nn, &dev), p)?;
        Ok((new_trainer(model).load_optimizer(&p.join("optim.bpk"))?, a))
    })? {
        start = step;
        trainer = tr;
        trainer.updates = step;
        saved = a;
    }
    // The moving average of the weights (`train.planner_ema`), from the online weights when none was saved.
    let mut avg =
        (t.planner_ema > 0.0).then(|| Ema::new(t.planner_ema, saved.unwrap_or_else(|| trainer.model.clone())));
    sampler.counter = start as u64;
    let mut log = StageLog::new("planner", t.planner_steps, start, opts.show_progress, metrics)?;
    if start >= t.planner_steps {
        return Ok(log.finish());
    }
    // Encoded only when updates are left (a resumed, finished stage skips it).
    println!("planner: encoding {} training frames with the frozen encoders", data.frames());
    let codes = Codes::encode(&encoders, nn, &sampler, data.frames(), &opts.device)?;
    for step in start..t.planner_steps {
        let mut rng = step_rng(opts.seed, 5, step);
        trainer.set_lr(t.planner_lr_schedule.at(t.planner_lr, step, t.planner_steps));
        let v = planner_update(&mut trainer, &codes, &mut sampler, &nn.diffusion, &mut rng, &dev)
            .context("planner stage")?;
        if let Some(a) = avg.as_mut() {
            a.refresh(&trainer.model, step + 1);
        }
        log.record(step, &LossValues(vec![("total", v)]), &[], t, metrics)?;
        if log.checkpoint_due(step, t) {
            save_trainer_with(&ckpt_dir, step, t, &trainer, avg.as_ref().map(Ema::average))?;
        }
    }
    Ok(log.finish())
}

/// How a training stage ended: its first and last logged total loss and its training time, over
/// every segment of a resumed run.
struct StageEnd {
    first_last: (f64, f64),
    seconds: f64,
}

/// Bookkeeping shared by the training stages: progress bar, first/last logged total loss, log lines
/// and metrics records every `train.log_every` updates (with the stage's training time so far),
/// checkpoint cadence.
struct StageLog {
    name: &'static str,
    steps: usize,
    bar: indicatif::ProgressBar,
    first: f64,
    last: f64,
    /// The stage's training time in earlier segments, and when this one began.
    past_seconds: f64,
    started: Instant,
}

impl StageLog {
    /// Starts (or continues, after update `start`) stage `name`: the rows it logged after `start`
    /// are dropped from the metrics, since it logs them again.
    fn new(name: &'static str, steps: usize, start: usize, show: bool, metrics: &mut MetricsLog) -> Result<StageLog> {
        let StagePast { first, last, seconds } = metrics.continue_stage(name, start as u64)?;
        let bar = crate::util::progress_bar(steps as u64, show, name);
        bar.set_position(start as u64);
        Ok(StageLog {
            name,
            steps,
            bar,
            first: first.unwrap_or(f64::NAN),
            last: last.unwrap_or(f64::NAN),
            past_seconds: seconds,
            started: Instant::now(),
        })
    }

    fn seconds(&self) -> f64 {
        self.past_seconds + self.started.elapsed().as_secs_f64()
    }

    fn last_step(&self, step: usize) -> bool {
        step + 1 == self.steps
    }

    fn record(
        &mut self,
        step: usize,
        v: &crate::nn::trainer::LossValues,
        extra: &[(&'static str, f64)],
        t: &crate::config::TrainConfig,
        metrics: &mut MetricsLog,
    ) -> Result<()> {
        self.bar.inc(1);
        self.bar.set_message(format!("{v}"));
        if (step + 1).is_multiple_of(t.log_every) || self.last_step(step) {
            let total = v.get("total").unwrap_or(f64::NAN);
            if self.first.is_nan() {
                self.first = total;
            }
            self.last = total;
            let mut vals = v.0.clone();
            vals.extend_from_slice(extra);
            vals.push((TIME_KEY, self.seconds()));
            metrics.log(self.name, step as u64 + 1, &vals)?;
            // The log line: above the bar on a terminal, plain stdout otherwise (files, CI).
            let line = format!("{} {:>6}/{} {v}", self.name, step + 1, self.steps);
            if self.bar.is_hidden() { println!("{line}") } else { self.bar.println(line) }
        }
        Ok(())
    }

    fn checkpoint_due(&self, step: usize, t: &crate::config::TrainConfig) -> bool {
        (step + 1).is_multiple_of(t.checkpoint_every) || self.last_step(step)
    }

    fn finish(self) -> StageEnd {
        self.bar.finish_and_clear();
        StageEnd { first_last: (self.first, self.last), seconds: self.seconds() }
    }
}

/// Saves model and optimiser as the checkpoint after update `step`.
fn save_trainer<M: Module>(
    dir: &Path,
    step: usize,
    t: &crate::config::TrainConfig,
    trainer: &crate::nn::trainer::Trainer<M>,
) -> Result<()> {
    save_trainer_with(dir, step, t, trainer, None)
}

/// [`save_trainer`], with a moving average of the weights beside them (`checkpoint::EMA_FILE`).
fn save_trainer_with<M: Module>(
    dir: &Path,
    step: usize,
    t: &crate::config::TrainConfig,
    trainer: &crate::nn::trainer::Trainer<M>,
    avg: Option<&M>,
) -> Result<()> {
    let save = |m: &M, path: PathBuf| m.clone().save_file(path).map_err(|e| anyhow::anyhow!("saving the model: {e:?}"));
    checkpoint::save(dir, step as u64 + 1, t.keep_checkpoints, |d| {
        save(&trainer.model, d.join(checkpoint::MODEL_FILE))?;
        if let Some(a) = avg {
            save(a, d.join(checkpoint::EMA_FILE))?;
        }
        trainer.save_optimizer(&d.join("optim.bpk"))
    })?;
    Ok(())
}

/// A PNG grid: 8 training frames (top) and their decodings Dec(g) (bottom); rgb mode only.
fn reconstruction_grid(model: &Dtamp, nn: &NnConfig, data: &Arc<PlayData>, path: &Path) -> Result<()> {
    if nn.obs != ObsMode::Rgb {
        return Ok(());
    }
    let s = nn.image_size;
    let n = 8.min(data.frames());
    let step = (data.frames() / n.max(1)).max(1);
    let frames: Vec<usize> = (0..n).map(|i| i * step).collect();
    let mut v = vec![0f32; n * 3 * s * s];
    for (i, &f) in frames.iter().enumerate() {
        crate::data::augment::normalize_chw(data.image(f), s, &mut v[i * 3 * s * s..(i + 1) * 3 * s * s]);
    }
    let model = model.valid();
    let dev = model.devices().first().cloned().context("model has no device")?;
    let obs = obs_tensor(v.clone(), n, 1, nn, &dev);
    let g = model.encode(&obs);
    let [b, t, d] = g.dims();
    let Some(dec) = model.decode(g.reshape([b * t, d])) else { return Ok(()) };
    let rec: Vec<f32> = dec.try_into_vec_as::<f32>().map_err(|e| anyhow::anyhow!("decoder output: {e:?}"))?;
    let mut grid = crate::viz::images::Grid::new(n, 2, s, 1, 0);
    let tile = 3 * s * s;
    for i in 0..n {
        grid.put(i, 0, &crate::viz::images::chw_to_rgb(&v[i * tile..(i + 1) * tile], s));
        grid.put(i, 1, &crate::viz::images::chw_to_rgb(&rec[i * tile..(i + 1) * tile], s));
    }
    grid.save(path)?;
    Ok(())
}
