//! The command layer (the binary's, never imported by the library): clap argument structs, one
//! function per subcommand applying its flags to the configuration (then validated once) and
//! calling the library; `calvin-train` composes training → evaluation → seed comparison here.

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use dtamp::config::Config;
use dtamp::eval::report::Report;
use dtamp::sim::{Camera, Env, Scene};
use dtamp::train::pipeline::{TrainOpts, TrainSummary};
use dtamp::train::timing::Part;
use std::path::PathBuf;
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
    /// Measure a state run's skill model on recorded windows: teacher-forced action error and
    /// closed-loop TCP error after one skill, beside the recorded commands and holding still.
    ProbeSkills(ProbeSkillsArgs),
}

#[derive(Args, Debug)]
pub struct ProbeSkillsArgs {
    #[command(flatten)]
    pub opts: dtamp::eval::skill_probe::SkillProbeOpts,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

#[derive(Args, Debug)]
pub struct ProbeArgs {
    #[command(flatten)]
    pub opts: dtamp::train::probe::ProbeOpts,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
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
    pub opts: dtamp::eval::EvalOpts,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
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
    /// What to train (default: train.method). Another method than dtamp trains into
    /// OUT/<run>-<method>.
    #[arg(long, value_enum)]
    pub method: Option<dtamp::config::Method>,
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
        args: dtamp::bench::nn::NnBenchArgs,
    },
}

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::CalvinTrain(a) => calvin_train(&a),
        Command::Render(a) => render(&a),
        Command::Skills(a) => skills(&a),
        Command::Collect(a) => collect(&a),
        Command::DataStats(a) => {
            let ds = dtamp::data::store::Dataset::open(&a.dataset)?;
            let stats = dtamp::data::stats::of_dataset(&ds)?;
            let name = a.dataset.display().to_string();
            let out = a.out.clone().unwrap_or_else(|| a.dataset.join("stats"));
            dtamp::data::stats::write(&stats, &name, &out)?;
            print!("{}", stats.markdown(&name));
            println!("\nwritten to {}", out.display());
            Ok(())
        }
        Command::Evaluate(a) => evaluate(&a),
        Command::DumpMilestones(a) => dump_milestones(&a),
        Command::ProbePlanner(a) => {
            let opts = dtamp::train::probe::ProbeOpts { device: device(&a.device)?, show_progress: true, ..a.opts };
            print!("{}", dtamp::train::probe::probe_planner(&opts)?.markdown());
            Ok(())
        }
        Command::ProbeSkills(a) => {
            let report = dtamp::eval::skill_probe::probe_skills(&a.opts, &device(&a.device)?)?;
            print!("{}", report.markdown());
            Ok(())
        }
        Command::Compare(a) => {
            let methods = dtamp::eval::compare::compare(&a.reports)?;
            dtamp::eval::compare::write(&methods, &a.out)?;
            print!("{}", dtamp::eval::compare::markdown(&methods));
            println!("written to {}", a.out.join("compare.md").display());
            Ok(())
        }
        Command::Bench(b) => match b.what {
            BenchWhat::Sim { steps, config } => {
                let cfg = Config::load_or_default(config.config.as_deref())?;
                let r = dtamp::bench::sim::bench_sim(&cfg, steps)?;
                dtamp::bench::sim::print_sim(&cfg, &r);
                Ok(())
            }
            BenchWhat::Collect { frames, config } => {
                let cfg = Config::load_or_default(config.config.as_deref())?;
                dtamp::bench::sim::bench_collect(&cfg, frames)
            }
            BenchWhat::Nn { args } => {
                print!("{}", dtamp::bench::nn::markdown(&dtamp::bench::nn::run(&args)?));
                Ok(())
            }
        },
    }
}

fn calvin_train(a: &TrainArgs) -> Result<()> {
    let mut cfg = Config::load_or_default(a.config.config.as_deref())?;
    if let Some(r) = &a.run {
        cfg.train.run = r.clone();
    }
    if let Some(m) = a.method {
        cfg.train.method = m;
        if cfg.train.method != dtamp::config::Method::Dtamp && a.run.is_none() {
            cfg.train.run = format!("{}-{}", cfg.train.run, cfg.train.method.name());
        }
    }
    if let Some(p) = a.random_action_prob {
        cfg.sim.random_action_prob = p;
        if p > 0.0 {
            cfg.train.dataset = format!("{}-p{p}", cfg.train.dataset);
            cfg.train.run = format!("{}-p{p}", cfg.train.run);
        }
    }
    if a.seeds == 0 {
        anyhow::bail!("--seeds must be ≥ 1");
    }
    if a.steps == Some(0) {
        anyhow::bail!("--steps 0: DTAMP would not train (a run without DTAMP networks cannot be evaluated); need ≥ 1");
    }
    if a.seeds > 1 && a.lmp_from.is_some() {
        anyhow::bail!("--lmp-from borrows one run's stage: it cannot be combined with --seeds {}", a.seeds);
    }
    let spec: dtamp::nn::device::DeviceSpec = a.device.parse()?;
    spec.check()?;
    cfg.validate("the command line")?;
    dtamp::train::pipeline::nn_config(&cfg)?;
    let opts = TrainOpts {
        out: a.out.clone(),
        seed: a.seed,
        device: spec.device(),
        steps: a.steps,
        resume: a.resume,
        lmp_from: a.lmp_from.clone(),
        show_progress: true,
        check_dataset: cfg.train.evaluate.then_some(dtamp::eval::check_closing_pairs as _),
    };
    if a.seeds == 1 {
        train_and_evaluate(&cfg, &opts)?;
        return Ok(());
    }
    // `--seeds n`: seeds S … S + n − 1, each into `<run>-s<seed>` (one dataset for all), then one
    // comparison of their evaluations (mean ± std over seeds) in `<out>/<run>-seeds/`.
    let mut evaluated = Vec::new();
    for k in 0..a.seeds as u64 {
        let seed = a.seed + k;
        let mut c = cfg.clone();
        c.train.run = format!("{}-s{seed}", cfg.train.run);
        println!("seed {seed} ({} of {}): run {}", k + 1, a.seeds, c.train.run);
        let (s, report) = train_and_evaluate(&c, &TrainOpts { seed, ..opts.clone() })?;
        if report.is_some() {
            evaluated.push(s.run_dir);
        }
    }
    if !evaluated.is_empty() {
        let dir = a.out.join(format!("{}-seeds", cfg.train.run));
        let methods = dtamp::eval::compare::compare(&evaluated)?;
        dtamp::eval::compare::write(&methods, &dir)?;
        print!("{}", dtamp::eval::compare::markdown(&methods));
        println!("seed comparison: {}", dir.join("compare.md").display());
    }
    Ok(())
}

/// Trains one run, then (with `train.evaluate`) scores it with its own `[eval]` into `<run>/eval`
/// (also for a run trained with random actions, whose evaluation would otherwise be named
/// `eval-p<prob>`: `compare`, `--seeds` and the summary find it there). A failed evaluation is
/// reported; the trained run is kept.
fn train_and_evaluate(cfg: &Config, opts: &TrainOpts) -> Result<(TrainSummary, Option<Report>)> {
    let mut s = dtamp::train::pipeline::calvin_train(cfg, opts)?;
    print_summary(&s);
    if !cfg.train.evaluate {
        return Ok((s, None));
    }
    let t0 = std::time::Instant::now();
    let eo = dtamp::eval::EvalOpts {
        dataset: Some(s.data_dir.clone()),
        out: Some(dtamp::run::RunDir::new(&s.run_dir).eval()),
        show_progress: opts.show_progress,
        ..dtamp::eval::EvalOpts::new(s.run_dir.clone(), opts.seed, opts.device.clone())
    };
    let report = dtamp::eval::evaluate(&eo);
    let secs = t0.elapsed().as_secs_f64();
    s.timing.add(Part::Eval, secs)?;
    // A run that could not be evaluated is kept, but the command fails.
    let report =
        Some(report.with_context(|| format!("{} is trained (kept), but its evaluation failed", s.run_dir.display()))?);
    if let Some(r) = &report {
        println!(
            "evaluation ({secs:.0} s): {}; report in {}",
            dtamp::eval::summary_line(r),
            eo.out.as_ref().expect("set above").join("report.md").display()
        );
    }
    Ok((s, report))
}

fn print_summary(s: &TrainSummary) {
    let fl = |x: Option<(f64, f64)>| x.map_or("skipped".to_string(), |(a, b)| format!("{a:.4} → {b:.4}"));
    let t = |p| s.timing.seconds(p);
    println!(
        "run {}: LMP loss {}, DTAMP loss {}, planner loss {}; data {:.0} s, LMP {:.0} s, labels {:.0} s, \
         DTAMP {:.0} s (data wait {:.1} %), planner {:.0} s",
        s.run_dir.display(),
        fl(s.lmp_first_last),
        fl(s.dtamp_first_last),
        fl(s.planner_first_last),
        t(Part::Data),
        t(Part::Lmp),
        t(Part::Labels),
        t(Part::Dtamp),
        100.0 * s.wait_fraction,
        t(Part::Planner)
    );
}

fn device(s: &str) -> Result<burn::prelude::Device> {
    let spec: dtamp::nn::device::DeviceSpec = s.parse()?;
    spec.check()?;
    Ok(spec.device())
}

/// The run folder of a command: `--run`, or runs/default.
fn run_dir(a: &RunArgs) -> PathBuf {
    a.run.clone().unwrap_or_else(|| PathBuf::from("runs/default"))
}

fn evaluate(a: &EvaluateArgs) -> Result<()> {
    let mut opts = a.opts.clone();
    // A trivial agent scores a dataset without any run; every other agent needs one.
    if opts.run.is_none() && !opts.agent.is_some_and(|k| k.is_trivial()) {
        opts.run = Some(PathBuf::from("runs/default"));
    }
    opts.device = device(&a.device)?;
    opts.show_progress = true;
    dtamp::eval::evaluate(&opts)?;
    Ok(())
}

fn dump_milestones(a: &DumpArgs) -> Result<()> {
    let opts = dtamp::eval::DumpOpts {
        run: run_dir(&a.run),
        out: a.run.out.clone(),
        dataset: a.run.dataset.clone(),
        pairs: a.pairs,
        tasks: a.tasks,
        seed: a.run.seed,
        device: device(&a.run.device)?,
        show_progress: true,
    };
    dtamp::eval::dump_milestones(&opts)?;
    Ok(())
}

fn collect(a: &CollectArgs) -> Result<()> {
    let mut cfg = Config::load_or_default(a.config.config.as_deref())?;
    if let Some(p) = a.random_action_prob {
        cfg.sim.random_action_prob = p;
    }
    if let Some(v) = a.validation_frames {
        cfg.collect.validation_frames = v;
    }
    if let Some(w) = a.workers {
        cfg.collect.workers = w;
    }
    if let Some(f) = a.frames {
        cfg.collect.frames = f;
    }
    cfg.validate("the command line")?;
    if cfg.collect.frames == 0 {
        anyhow::bail!("--frames must be ≥ 1");
    }
    let (frames, workers) = (cfg.collect.frames, cfg.collect.workers);
    println!(
        "collecting {frames} + {} validation frames with {workers} workers into {}: {}",
        cfg.collect.validation_frames,
        a.out.display(),
        dtamp::play::collect::describe(&cfg.collect)
    );
    let s = dtamp::play::collect::collect(&cfg, &a.out, frames, workers, a.seed, a.resume, true)?;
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
    let ds = dtamp::data::store::Dataset::open(&a.out)?;
    println!("{}", dtamp::data::stats::of_dataset(&ds)?.headline());
    println!("(`dtamp data-stats {}` for the full statistics)", a.out.display());
    Ok(())
}

fn skills(a: &SkillsArgs) -> Result<()> {
    if a.attempts == 0 {
        anyhow::bail!("--attempts must be ≥ 1");
    }
    let cfg = Config::load_or_default(a.config.config.as_deref())?;
    let style = if a.play_style { None } else { Some(dtamp::play::teleop::Style::EXACT) };
    let t0 = std::time::Instant::now();
    let stats = dtamp::play::measure::measure_all(&cfg, a.attempts, a.seed, style, a.only.as_deref())?;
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
    let mut env = Env::with_renderer(Arc::clone(&scene), &cfg.sim, &cfg.render)?;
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
            dtamp::util::write_rgb_png(&path, size, rgb)?;
        }
    }
    println!("wrote {} PNGs to {}", 2 * phases.len(), a.out.display());
    Ok(())
}
