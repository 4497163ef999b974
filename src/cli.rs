//! Command-line interface: parsing only; each subcommand calls one function.

use crate::config::Config;
use crate::sim::{Camera, Env, Scene};
use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Parser, Debug)]
#[command(name = "dtamp", version, about = "DTAMP on a CALVIN-like MuJoCo tabletop")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// The whole pipeline: collect play data if missing, pretrain Play-LMP, label skills, train DTAMP.
    CalvinTrain(TrainArgs),
    /// Reset the scene, run a few scripted moves and write both cameras' PNGs.
    Render(RenderArgs),
    /// Collect scripted play data into an HDF5 dataset folder (crash-safe, resumable).
    Collect(CollectArgs),
    /// Measure each scripted skill's success with the task oracle (a Markdown table).
    Skills(SkillsArgs),
    /// Statistics of a dataset's action labels and tasks, to check before training on it.
    DataStats(DataStatsArgs),
    /// Benchmarks (printed as tables).
    Bench(BenchArgs),
    /// Score a trained run (or a trivial agent on a dataset) on goal-image chains of 1, 2 and 3 tasks.
    Evaluate(EvaluateArgs),
    /// Decode each planned milestone of a few pairs into a PNG strip (and a rollout GIF).
    DumpMilestones(DumpArgs),
    /// One success table (Markdown + JSON + PNG) of several runs' evaluation reports.
    Compare(CompareArgs),
    /// Measure a run's milestone planner on held-out sequences (encoders frozen), then train it further.
    ProbePlanner(ProbeArgs),
}

#[derive(Args, Debug)]
pub struct ProbeArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Planner updates on the frozen milestone codes after the first measurement (0: measure only).
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    /// Learning rate of those updates (default: the run's dtamp.lr).
    #[arg(long)]
    pub lr: Option<f64>,
    /// Sequences per update (default: the run's dtamp.batch_size).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Start from a freshly initialised U-Net instead of the run's.
    #[arg(long)]
    pub fresh: bool,
    /// Width (unet.dim) of a fresh U-Net; implies --fresh.
    #[arg(long)]
    pub unet_dim: Option<usize>,
    /// diffusion.latent_scale of a fresh U-Net; implies --fresh.
    #[arg(long)]
    pub latent_scale: Option<f64>,
    /// diffusion.prediction of a fresh U-Net ("epsilon" or "x0"); implies --fresh.
    #[arg(long, value_parser = parse_prediction)]
    pub prediction: Option<crate::nn::config::Prediction>,
    /// Held-out sequences (validation episodes) measured.
    #[arg(long, default_value_t = 64)]
    pub sequences: usize,
}

fn parse_prediction(s: &str) -> Result<crate::nn::config::Prediction, String> {
    match s {
        "epsilon" => Ok(crate::nn::config::Prediction::Epsilon),
        "x0" => Ok(crate::nn::config::Prediction::X0),
        _ => Err(format!("{s:?}: expected \"epsilon\" or \"x0\"")),
    }
}

#[derive(Args, Debug)]
pub struct CompareArgs {
    /// Runs (their eval/report.json), report folders or report.json files.
    #[arg(required = true)]
    pub reports: Vec<PathBuf>,
    /// Output folder for compare.md / compare.json / compare.png.
    #[arg(long, default_value = "runs/compare")]
    pub out: PathBuf,
}

#[derive(Args, Debug)]
pub struct RunArgs {
    /// The training run folder (default: runs/default; `evaluate` with a trivial agent needs none).
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Dataset folder (default: the run's train.dataset).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Output folder (default: inside the run).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

#[derive(Args, Debug)]
pub struct EvaluateArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Rollouts per number of tasks (default: eval.rollouts).
    #[arg(long)]
    pub rollouts: Option<usize>,
    /// Numbers of tasks, e.g. 1,2,3 (default: eval.tasks).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Option<Vec<usize>>,
    /// dtamp, dtamp_replan, dtamp_no_planner, dtamp_recorded, gcbc, play_lmp, skill_replay, or the
    /// trivial agents replay, random and zero, which need no --run (default: eval.agent; runs of the
    /// gcbc and play_lmp methods use their own agent).
    #[arg(long)]
    pub agent: Option<String>,
    /// windows (pairs start at the play's skill windows, every pair its own event) or reference (the
    /// released script's pairs from every start frame) (default: eval.protocol).
    #[arg(long)]
    pub protocol: Option<String>,
    /// Held-out evaluation: score the run on this dataset's validation pairs (e.g. another play
    /// seed); a dataset of another scene, controller or image size is refused.
    #[arg(long, value_name = "DATASET", conflicts_with = "dataset")]
    pub pairs_from: Option<PathBuf>,
    /// Planner ablation: config, ddpm, ddim or paper_eq10 (default: eval.sampler).
    #[arg(long)]
    pub sampler: Option<String>,
    /// Planner ablation: DDIM reverse steps k.
    #[arg(long)]
    pub ddim_steps: Option<usize>,
    /// Planner ablation: minimum-temporal-distance guidance on or off.
    #[arg(long)]
    pub guidance: Option<Toggle>,
    /// Planner ablation: Δ_target / Δ_max of the guidance, in (0, 1] (turns the guidance on).
    #[arg(long)]
    pub delta_target: Option<f64>,
    /// δ: squared milestone distance that counts as reached (default: eval.delta).
    #[arg(long)]
    pub delta: Option<f64>,
    /// τ_lim: steps before a milestone is given up (default: eval.tau_lim).
    #[arg(long)]
    pub tau_lim: Option<usize>,
    /// Skill decoder output → action: mean (the reference), mode or sample (default: eval.skill_action).
    #[arg(long)]
    pub skill_action: Option<String>,
    /// Robustness: probability of a random action per step (default: the run's sim.random_action_prob).
    #[arg(long)]
    pub random_action_prob: Option<f64>,
    /// Simulator worker threads (default: eval.workers).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Only pairs whose target tasks include this one (e.g. open_drawer).
    #[arg(long)]
    pub only_task: Option<String>,
    /// Pair order: shortest (every n shortest first), spread (evenly over the lengths) or per_task
    /// (the reference's one-task protocol: shortest first per task) (default: eval.pair_order).
    #[arg(long)]
    pub pair_order: Option<String>,
}

/// The config enum named by a flag's value (its TOML spelling), or an error naming the flag,
/// the value and the `choices`.
fn choice<T: serde::de::DeserializeOwned>(value: &Option<String>, flag: &str, choices: &str) -> Result<Option<T>> {
    value
        .as_deref()
        .map(|v| {
            toml::Value::String(v.into())
                .try_into::<T>()
                .map_err(|_| anyhow::anyhow!("{flag} {v}: unknown value; choose {choices}"))
        })
        .transpose()
}

/// `on` / `off`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Toggle {
    On,
    Off,
}

#[derive(Args, Debug)]
pub struct DumpArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Pairs to dump.
    #[arg(long, default_value_t = 4)]
    pub pairs: usize,
    /// Number of tasks of the dumped pairs.
    #[arg(long, default_value_t = 3)]
    pub tasks: usize,
}

#[derive(Args, Debug)]
pub struct ConfigArg {
    /// TOML config file (default: the embedded configs/default.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Seed of the random block placement.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder for the PNGs.
    #[arg(long, default_value = "out/render")]
    pub out: PathBuf,
    #[command(flatten)]
    pub config: ConfigArg,
}

#[derive(Args, Debug)]
pub struct TrainArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    /// Runs folder (the run is written to OUT/<train.run>/).
    #[arg(long, default_value = "runs")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// DTAMP updates (default: train.dtamp_steps).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Continue from the run's last valid checkpoints (and an unfinished collection).
    #[arg(long)]
    pub resume: bool,
    /// What to train: dtamp, dtamp_no_lmp, dtamp_no_recon, dtamp_no_gcil, gcbc or play_lmp
    /// (default: train.method). Another method than dtamp trains into OUT/<run>-<method>.
    #[arg(long)]
    pub method: Option<String>,
    /// Run name (default: train.run).
    #[arg(long)]
    pub run: Option<String>,
    /// Train (and evaluate) this many seeds, --seed, --seed + 1, …, into OUT/<run>-s<seed>, then
    /// compare them (mean ± std over seeds) in OUT/<run>-seeds/.
    #[arg(long, default_value_t = 1)]
    pub seeds: usize,
    /// Robustness experiment: collect and evaluate with this probability of a random action
    /// (sets sim.random_action_prob; the dataset and the run get a -p<prob> suffix).
    #[arg(long)]
    pub random_action_prob: Option<f64>,
    /// Borrow the finished Play-LMP stage (checkpoint, skill labels, loss rows) of this run folder
    /// instead of training it: ablations of one seed share one pretraining. Refused unless that run
    /// trained the same networks, LMP updates, dataset and seed.
    #[arg(long, value_name = "RUN_DIR")]
    pub lmp_from: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct CollectArgs {
    /// Frames of training play (default: collect.frames in the config).
    #[arg(long)]
    pub frames: Option<usize>,
    /// Frames of validation play, in episodes of their own (default: collect.validation_frames).
    #[arg(long)]
    pub validation_frames: Option<usize>,
    /// Worker threads, each with its own environment and GL context (default: collect.workers).
    #[arg(long)]
    pub workers: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Dataset folder.
    #[arg(long, default_value = "calvin_data/play")]
    pub out: PathBuf,
    /// Continue an interrupted collection in --out from its complete episodes.
    #[arg(long)]
    pub resume: bool,
    /// Robustness: probability that a step executes a random action (default: sim.random_action_prob).
    #[arg(long)]
    pub random_action_prob: Option<f64>,
    #[command(flatten)]
    pub config: ConfigArg,
}

#[derive(Args, Debug)]
pub struct DataStatsArgs {
    /// The dataset folder.
    pub dataset: PathBuf,
    /// Where stats.md, stats.json and the histogram PNGs go (default: DATASET/stats).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct SkillsArgs {
    /// Attempts per skill.
    #[arg(long, default_value_t = 50)]
    pub attempts: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Use play styles (speeds, gains, noise, pauses, via-points; drawn per attempt, as in
    /// collection) instead of the exact scripts.
    #[arg(long)]
    pub play_style: bool,
    /// Only the tasks whose name contains this (e.g. rotate, drawer).
    #[arg(long)]
    pub only: Option<String>,
    #[command(flatten)]
    pub config: ConfigArg,
}

#[derive(Args, Debug)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchWhat,
}

#[derive(Subcommand, Debug)]
pub enum BenchWhat {
    /// Physics steps/s, control steps/s without rendering and with both cameras, one thread.
    Sim {
        /// Control steps to time.
        #[arg(long, default_value_t = 3000)]
        steps: usize,
        #[command(flatten)]
        config: ConfigArg,
    },
    /// Collection frames/s with 1 and 2 workers (a temporary dataset, deleted afterwards).
    Collect {
        /// Frames per measurement.
        #[arg(long, default_value_t = 2000)]
        frames: usize,
        #[command(flatten)]
        config: ConfigArg,
    },
    /// Neural modules: DTAMP/LMP update, DDPM vs DDIM planning and control-step latency.
    Nn {
        #[command(flatten)]
        args: crate::nn::bench::NnBenchArgs,
    },
}

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::CalvinTrain(a) => calvin_train(&a),
        Command::Render(a) => render(&a),
        Command::Skills(a) => skills(&a),
        Command::Collect(a) => collect(&a),
        Command::DataStats(a) => {
            let ds = crate::data::store::Dataset::open(&a.dataset)?;
            let stats = crate::data::stats::of_dataset(&ds)?;
            let name = a.dataset.display().to_string();
            let out = a.out.clone().unwrap_or_else(|| a.dataset.join("stats"));
            crate::data::stats::write(&stats, &name, &out)?;
            print!("{}", stats.markdown(&name));
            println!("\nwritten to {}", out.display());
            Ok(())
        }
        Command::Evaluate(a) => evaluate(&a),
        Command::DumpMilestones(a) => dump_milestones(&a),
        Command::ProbePlanner(a) => {
            let opts = crate::train::probe::ProbeOpts {
                run: run_dir(&a.run),
                dataset: a.run.dataset.clone(),
                out: a.run.out.clone(),
                steps: a.steps,
                lr: a.lr,
                batch: a.batch,
                fresh: a.fresh,
                unet_dim: a.unet_dim,
                latent_scale: a.latent_scale,
                prediction: a.prediction,
                sequences: a.sequences,
                seed: a.run.seed,
                device: device(&a.run.device)?,
                show_progress: true,
            };
            print!("{}", crate::train::probe::probe_planner(&opts)?.markdown());
            Ok(())
        }
        Command::Compare(a) => {
            let methods = crate::eval::compare::compare(&a.reports)?;
            crate::eval::compare::write(&methods, &a.out)?;
            print!("{}", crate::eval::compare::markdown(&methods));
            println!("written to {}", a.out.join("compare.md").display());
            Ok(())
        }
        Command::Bench(b) => match b.what {
            BenchWhat::Sim { steps, config } => {
                let cfg = Config::load_or_default(config.config.as_deref())?;
                let r = crate::bench::bench_sim(&cfg, steps)?;
                crate::bench::print_sim(&cfg, &r);
                Ok(())
            }
            BenchWhat::Collect { frames, config } => {
                let cfg = Config::load_or_default(config.config.as_deref())?;
                crate::bench::bench_collect(&cfg, frames)
            }
            BenchWhat::Nn { args } => {
                print!("{}", crate::nn::bench::markdown(&crate::nn::bench::run(&args)?));
                Ok(())
            }
        },
    }
}

/// Writes `rgb` (size × size × 3) as a PNG, atomically (temp file + rename).
pub fn write_png(path: &Path, size: u32, rgb: &[u8]) -> Result<()> {
    let img = image::RgbImage::from_raw(size, size, rgb.to_vec()).context("image buffer has the wrong size")?;
    let tmp = path.with_extension("png.tmp");
    img.save_with_format(&tmp, image::ImageFormat::Png).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

fn calvin_train(a: &TrainArgs) -> Result<()> {
    let mut cfg = Config::load_or_default(a.config.config.as_deref())?;
    if let Some(r) = &a.run {
        cfg.train.run = r.clone();
    }
    if let Some(m) = &a.method {
        cfg.train.method = crate::config::Method::parse(m).map_err(anyhow::Error::msg)?;
        if cfg.train.method != crate::config::Method::Dtamp && a.run.is_none() {
            cfg.train.run = format!("{}-{}", cfg.train.run, cfg.train.method.name());
        }
    }
    if let Some(p) = a.random_action_prob {
        if !(0.0..=1.0).contains(&p) {
            anyhow::bail!("--random-action-prob {p}: must be a probability in [0, 1]");
        }
        cfg.sim.random_action_prob = p;
        if p > 0.0 {
            cfg.train.dataset = format!("{}-p{p}", cfg.train.dataset);
            cfg.train.run = format!("{}-p{p}", cfg.train.run);
        }
    }
    if a.seeds == 0 {
        anyhow::bail!("--seeds must be ≥ 1");
    }
    if a.seeds > 1 && a.lmp_from.is_some() {
        anyhow::bail!("--lmp-from borrows one run's stage: it cannot be combined with --seeds {}", a.seeds);
    }
    let spec: crate::nn::device::DeviceSpec = a.device.parse()?;
    crate::train::pipeline::nn_config(&cfg)?;
    let opts = crate::train::pipeline::TrainOpts {
        out: a.out.clone(),
        seed: a.seed,
        device: spec.device(),
        steps: a.steps,
        resume: a.resume,
        lmp_from: a.lmp_from.clone(),
        show_progress: true,
    };
    if a.seeds == 1 {
        print_summary(&crate::train::pipeline::calvin_train(&cfg, &opts)?);
        return Ok(());
    }
    let (runs, compare) = crate::train::pipeline::calvin_train_seeds(&cfg, &opts, a.seeds)?;
    for s in &runs {
        print_summary(s);
    }
    if let Some(dir) = compare {
        print!("{}", std::fs::read_to_string(dir.join("compare.md"))?);
        println!("seed comparison: {}", dir.join("compare.md").display());
    }
    Ok(())
}

fn print_summary(s: &crate::train::pipeline::TrainSummary) {
    let fl = |x: Option<(f64, f64)>| x.map_or("skipped".to_string(), |(a, b)| format!("{a:.4} → {b:.4}"));
    println!(
        "run {}: LMP loss {}, DTAMP loss {}, planner loss {}; data {:.0} s, LMP {:.0} s, labels {:.0} s, \
         DTAMP {:.0} s (data wait {:.1} %), planner {:.0} s",
        s.run_dir.display(),
        fl(s.lmp_first_last),
        fl(s.dtamp_first_last),
        fl(s.planner_first_last),
        s.seconds[0],
        s.seconds[1],
        s.seconds[2],
        s.seconds[3],
        100.0 * s.wait_fraction,
        s.seconds[4]
    );
    if let Some(e) = &s.eval {
        println!("evaluation ({:.0} s): {e}; report in {}", s.seconds[5], s.run_dir.join("eval/report.md").display());
    }
}

fn device(s: &str) -> Result<burn::prelude::Device> {
    let spec: crate::nn::device::DeviceSpec = s.parse()?;
    Ok(spec.device())
}

/// The run folder of a command: `--run`, or runs/default.
fn run_dir(a: &RunArgs) -> PathBuf {
    a.run.clone().unwrap_or_else(|| PathBuf::from("runs/default"))
}

fn evaluate(a: &EvaluateArgs) -> Result<()> {
    let agent = a.agent.as_deref().map(crate::config::AgentKind::parse).transpose().map_err(anyhow::Error::msg)?;
    // A trivial agent scores a dataset without any run; every other agent needs one.
    let run = match (&a.run.run, agent) {
        (None, Some(k)) if k.is_trivial() => None,
        _ => Some(run_dir(&a.run)),
    };
    let opts = crate::eval::EvalOpts {
        run,
        out: a.run.out.clone(),
        dataset: a.run.dataset.clone(),
        pairs_from: a.pairs_from.clone(),
        protocol: choice(&a.protocol, "--protocol", "windows or reference")?,
        rollouts: a.rollouts,
        tasks: a.tasks.clone(),
        agent,
        workers: a.workers,
        only_task: a.only_task.clone(),
        pair_order: choice(&a.pair_order, "--pair-order", "shortest, spread or per_task")?,
        planner: crate::eval::PlannerOverrides {
            sampler: choice(&a.sampler, "--sampler", "config, ddpm, ddim or paper_eq10")?,
            ddim_steps: a.ddim_steps,
            guidance: a.guidance.map(|g| g == Toggle::On),
            delta_target: a.delta_target,
            delta: a.delta,
            tau_lim: a.tau_lim,
            skill_action: choice(&a.skill_action, "--skill-action", "mean, mode or sample")?,
        },
        random_action_prob: a.random_action_prob,
        seed: a.run.seed,
        device: device(&a.run.device)?,
        show_progress: true,
    };
    crate::eval::evaluate(&opts)?;
    Ok(())
}

fn dump_milestones(a: &DumpArgs) -> Result<()> {
    let opts = crate::eval::DumpOpts {
        run: run_dir(&a.run),
        out: a.run.out.clone(),
        dataset: a.run.dataset.clone(),
        pairs: a.pairs,
        tasks: a.tasks,
        seed: a.run.seed,
        device: device(&a.run.device)?,
        show_progress: true,
    };
    crate::eval::dump_milestones(&opts)?;
    Ok(())
}

fn collect(a: &CollectArgs) -> Result<()> {
    let mut cfg = Config::load_or_default(a.config.config.as_deref())?;
    if let Some(p) = a.random_action_prob {
        if !(0.0..=1.0).contains(&p) {
            anyhow::bail!("--random-action-prob {p}: must be a probability in [0, 1]");
        }
        cfg.sim.random_action_prob = p;
    }
    let frames = a.frames.unwrap_or(cfg.collect.frames);
    if let Some(v) = a.validation_frames {
        if v == 0 {
            anyhow::bail!("--validation-frames must be ≥ 1 (the evaluation pairs come from them)");
        }
        cfg.collect.validation_frames = v;
    }
    let workers = a.workers.unwrap_or(cfg.collect.workers);
    println!(
        "collecting {frames} + {} validation frames with {workers} workers into {}: {}",
        cfg.collect.validation_frames,
        a.out.display(),
        crate::play::collect::describe(&cfg.collect)
    );
    let s = crate::play::collect::collect(&cfg, &a.out, frames, workers, a.seed, a.resume, true)?;
    println!(
        "{} episodes, {} frames, {} annotated tasks; evaluation pairs 1/2/3 tasks: windows {} / {} / {}, \
         reference {} / {} / {}; {:.0} s ({:.0} frames/s){}",
        s.episodes,
        s.frames,
        s.annotated_tasks,
        s.window_pairs[0],
        s.window_pairs[1],
        s.window_pairs[2],
        s.pairs[0],
        s.pairs[1],
        s.pairs[2],
        s.seconds,
        s.frames as f64 / s.seconds,
        if s.replaced_workers > 0 {
            format!(", {} worker environments rebuilt", s.replaced_workers)
        } else {
            String::new()
        }
    );
    let ds = crate::data::store::Dataset::open(&a.out)?;
    println!("{}", crate::data::stats::of_dataset(&ds)?.headline());
    println!("(`dtamp data-stats {}` for the full statistics)", a.out.display());
    Ok(())
}

fn skills(a: &SkillsArgs) -> Result<()> {
    if a.attempts == 0 {
        anyhow::bail!("--attempts must be ≥ 1");
    }
    let cfg = Config::load_or_default(a.config.config.as_deref())?;
    let style = if a.play_style { None } else { Some(crate::play::teleop::Style::EXACT) };
    let t0 = std::time::Instant::now();
    let stats = crate::play::measure::measure_all(&cfg, a.attempts, a.seed, style, a.only.as_deref())?;
    if stats.is_empty() {
        anyhow::bail!("--only {}: no task name contains it", a.only.as_deref().unwrap_or(""));
    }
    println!("| task | successes / attempts | success | mean steps |");
    println!("|---|---|---|---|");
    for s in &stats {
        println!("| {} | {} / {} | {:.0} % | {:.0} |", s.task, s.successes, s.attempts, 100.0 * s.rate(), s.mean_steps);
    }
    let (ok, n): (usize, usize) = stats.iter().fold((0, 0), |(o, n), s| (o + s.successes, n + s.attempts));
    println!(
        "\nall skills: {ok} / {n} ({:.1} %), {:.0} s",
        100.0 * ok as f64 / n.max(1) as f64,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

fn render(a: &RenderArgs) -> Result<()> {
    let cfg = Config::load_or_default(a.config.config.as_deref())?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let scene = Scene::load(cfg.render.static_size.max(cfg.render.gripper_size))?;
    let mut env = Env::with_renderer(Arc::clone(&scene), &cfg)?;
    env.reset(a.seed);
    let mut images = env.new_images()?;
    // (name, steps, action): a short scripted tour — reach over the table, descend, close.
    let phases: [(&str, usize, [f64; 7]); 4] = [
        ("reset", 0, [0.0; 7]),
        ("right", 12, [1.0, 0.3, 0.0, 0.0, 0.0, 0.0, 1.0]),
        ("down", 8, [0.0, 0.0, -1.0, 0.0, 0.0, 0.4, 1.0]),
        ("close", 10, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]),
    ];
    for (i, (name, steps, action)) in phases.iter().enumerate() {
        for _ in 0..*steps {
            env.step(action)?;
        }
        env.render_images(&mut images)?;
        for (cam, size, rgb) in [
            (Camera::Static, images.static_size, &images.rgb_static),
            (Camera::Gripper, images.gripper_size, &images.rgb_gripper),
        ] {
            let cam_name = if cam == Camera::Static { "static" } else { "gripper" };
            let path = a.out.join(format!("{i}_{name}_{cam_name}.png"));
            write_png(&path, size, rgb)?;
        }
    }
    println!("wrote {} PNGs to {}", 2 * phases.len(), a.out.display());
    Ok(())
}

/// A progress bar with ETA (hidden when `show` is false, e.g. in tests).
pub fn progress_bar(len: u64, show: bool, label: &str) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{label:>8} [{{elapsed_precise}}] {{bar:40}} {{pos}}/{{len}} ({{per_sec}}, ETA {{eta}}) {{msg}}"
        ))
        .expect("template"),
    );
    bar
}
