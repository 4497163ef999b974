//! A training run on disk, `runs/<name>/`: [`RunDir`] names every file in it, and a finished (or
//! interrupted) run's configuration, latest valid checkpoints and state normaliser load here for
//! inference (with the changes of the run's `train.method`).

use crate::agent::dtamp::DtampPolicy;
use crate::agent::play_lmp::LmpPolicy;
use crate::config::Config;
use crate::data::features::state_width_error;
use crate::data::normalize::MinMaxNormalizer;
use crate::nn::config::NnConfig;
use crate::nn::dtamp::Dtamp;
use crate::nn::models::lmp::Lmp;
use crate::train::checkpoint;
use crate::train::pipeline::nn_config;
use anyhow::{Context, Result, anyhow, bail};
use burn::prelude::*;
use std::path::{Path, PathBuf};

/// A training stage with checkpoints of its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    Lmp,
    Dtamp,
    /// The planner-only updates on frozen codes (`train.planner_steps`).
    Planner,
}

impl Stage {
    pub fn name(self) -> &'static str {
        match self {
            Stage::Lmp => "lmp",
            Stage::Dtamp => "dtamp",
            Stage::Planner => "planner",
        }
    }
}

/// The folder of a run and every file name in it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDir(PathBuf);

impl RunDir {
    pub fn new(path: impl Into<PathBuf>) -> RunDir {
        RunDir(path.into())
    }

    pub fn path(&self) -> &Path {
        &self.0
    }

    /// The application configuration the run was trained with.
    pub fn config(&self) -> PathBuf {
        self.0.join("config.toml")
    }

    /// The run's copy of its network configuration.
    pub fn nn_config(&self) -> PathBuf {
        self.0.join("nn.toml")
    }

    /// The state normaliser (min–max of the training frames).
    pub fn state_normalizer(&self) -> PathBuf {
        self.0.join("state_normalizer.json")
    }

    /// Seed, method, dataset and borrowed stage (`train::record`).
    pub fn record(&self) -> PathBuf {
        self.0.join("run.json")
    }

    pub fn metrics(&self) -> PathBuf {
        self.0.join("metrics.jsonl")
    }

    pub fn timing(&self) -> PathBuf {
        self.0.join("timing.json")
    }

    pub fn checkpoints_root(&self) -> PathBuf {
        self.0.join("checkpoints")
    }

    pub fn checkpoints(&self, stage: Stage) -> PathBuf {
        self.checkpoints_root().join(stage.name())
    }

    /// The run's own evaluation report folder.
    pub fn eval(&self) -> PathBuf {
        self.0.join("eval")
    }

    /// The skill labels of the run's LMP stage (`train::skill_file`).
    pub fn skills(&self) -> PathBuf {
        self.0.join("skills.bin")
    }

    pub fn reconstructions(&self) -> PathBuf {
        self.0.join("reconstructions.png")
    }
}

/// The run a probe reads, its dataset and where the probe writes: the flags `probe-planner` and
/// `probe-skills` share.
#[derive(Debug, Clone, clap::Args)]
pub struct ProbeTarget {
    /// The training run.
    #[arg(long, default_value = "runs/default")]
    pub run: PathBuf,
    /// Dataset folder (default: the run's `train.dataset`).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Output folder (default: a folder inside the run named after the probe).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

impl ProbeTarget {
    /// The output folder (`--out`, else RUN/`name`), created before any work.
    pub fn out_dir(&self, name: &str) -> Result<PathBuf> {
        let out = self.out.clone().unwrap_or_else(|| self.run.join(name));
        std::fs::create_dir_all(&out).with_context(|| format!("creating the output folder {}", out.display()))?;
        Ok(out)
    }
}

/// The run's configuration (`config.toml`, written when training starts).
pub fn run_config(run: &Path) -> Result<Config> {
    let path = RunDir::new(run).config();
    if !path.exists() {
        bail!("{}: not a training run (no config.toml; train one with `dtamp calvin-train`)", run.display());
    }
    Ok(Config::load(&path)?)
}

/// The newest checkpoint of a stage that verifies, or an error naming the folder.
pub fn latest_checkpoint(run: &Path, stage: Stage) -> Result<(u64, PathBuf)> {
    let dir = RunDir::new(run).checkpoints(stage);
    checkpoint::latest_valid(&dir, |w| eprintln!("warning: {w}")).ok_or_else(|| {
        anyhow!(
            "{}: no valid {} checkpoint (train the run first with `dtamp calvin-train`)",
            dir.display(),
            stage.name()
        )
    })
}

/// The networks a run trained: its network configuration (the run's `nn.toml`, or `train.nn` for
/// runs without a copy) with its method's changes, and its state normaliser.
pub fn run_networks(run: &Path, cfg: &Config) -> Result<(NnConfig, MinMaxNormalizer)> {
    let nn_file = RunDir::new(run).nn_config();
    let base = if nn_file.exists() { NnConfig::load(&nn_file)? } else { nn_config(cfg)? };
    let nn = cfg.train.method.networks(&base);
    if let Some(e) = (nn.obs == crate::nn::config::ObsMode::State).then(|| state_width_error(nn.state_dim)).flatten() {
        bail!("{e} ({})", nn_file.display());
    }
    let norm_file = RunDir::new(run).state_normalizer();
    let state_norm: MinMaxNormalizer = match std::fs::read_to_string(&norm_file) {
        Ok(text) => serde_json::from_str(&text).with_context(|| format!("reading {}", norm_file.display()))?,
        Err(_) if nn.obs == crate::nn::config::ObsMode::Rgb => {
            MinMaxNormalizer { min: vec![0.0; nn.state_dim], max: vec![0.0; nn.state_dim] }
        }
        Err(e) => bail!("{}: {e} (state-mode runs need their normaliser)", norm_file.display()),
    };
    Ok((nn, state_norm))
}

/// The run's trained DTAMP networks: its latest DTAMP checkpoint, with the planner of the latest
/// planner-only checkpoint (`train.planner_steps`) when the run has one.
pub fn load_dtamp(run: &Path, nn: &NnConfig, device: &Device) -> Result<Dtamp> {
    let (_, ckpt) = latest_checkpoint(run, Stage::Dtamp)?;
    let mut dtamp = checkpoint::load_model(Dtamp::new(nn, device), &ckpt)?;
    let planner_dir = RunDir::new(run).checkpoints(Stage::Planner);
    if let Some((_, p)) = checkpoint::latest_valid(&planner_dir, |w| eprintln!("warning: {w}")) {
        // The moving average of the weights when the stage kept one (`train.planner_ema`).
        dtamp.planner = match checkpoint::load_average(dtamp.planner.clone(), &p)? {
            Some(avg) => avg,
            None => checkpoint::load_model(dtamp.planner, &p)?,
        };
    }
    Ok(dtamp)
}

/// Loads the trained DTAMP networks of a run and, when its method uses one, the frozen skill
/// decoder (inference copies). A Play-LMP run has no DTAMP networks: an error says so.
pub fn load_policy(run: &Path, device: &Device) -> Result<(Config, DtampPolicy)> {
    let cfg = run_config(run)?;
    let method = cfg.train.method;
    if !method.trains_dtamp() {
        bail!("{}: a {} run has no DTAMP networks; evaluate it with --agent play_lmp", run.display(), method.name());
    }
    let (nn, state_norm) = run_networks(run, &cfg)?;
    let dtamp = load_dtamp(run, &nn, device)?;
    let skill_decoder = if method.uses_lmp() {
        let (_, lmp_ckpt) = latest_checkpoint(run, Stage::Lmp)?;
        Some(checkpoint::load_model(Lmp::new(&nn, device), &lmp_ckpt)?.decoder)
    } else {
        None
    };
    let policy = DtampPolicy { dtamp, skill_decoder, state_norm, device: device.clone(), nn };
    Ok((cfg, policy))
}

/// Loads the Play-LMP networks of a run (any method that pretrains Play-LMP).
pub fn load_lmp(run: &Path, device: &Device) -> Result<(Config, LmpPolicy)> {
    let cfg = run_config(run)?;
    if !cfg.train.method.uses_lmp() {
        bail!("{}: a {} run trains no Play-LMP model", run.display(), cfg.train.method.name());
    }
    let (nn, state_norm) = run_networks(run, &cfg)?;
    let (_, lmp_ckpt) = latest_checkpoint(run, Stage::Lmp)?;
    let lmp = checkpoint::load_model(Lmp::new(&nn, device), &lmp_ckpt)?;
    Ok((cfg, LmpPolicy { nn, lmp, state_norm, device: device.clone() }))
}
