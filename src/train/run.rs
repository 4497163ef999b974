//! A finished (or interrupted) training run on disk, `runs/<name>/`: its configuration copy, the
//! latest valid LMP and DTAMP checkpoints and the state normaliser, loaded for inference (with the
//! changes of the run's `train.method`).

use crate::agent::dtamp::DtampPolicy;
use crate::agent::play_lmp::LmpPolicy;
use crate::config::Config;
use crate::nn::config::NnConfig;
use crate::nn::dtamp::Dtamp;
use crate::nn::lmp::Lmp;
use crate::nn::perception::MinMaxNormalizer;
use crate::train::checkpoint;
use crate::train::pipeline::{NN_CONFIG_FILE, STATE_NORMALIZER_FILE, nn_config};
use anyhow::{Context, Result, anyhow, bail};
use burn::prelude::*;
use std::path::{Path, PathBuf};

/// The run's configuration (`config.toml`, written when training starts).
pub fn run_config(run: &Path) -> Result<Config> {
    let path = run.join("config.toml");
    if !path.exists() {
        bail!("{}: not a training run (no config.toml; train one with `dtamp calvin-train`)", run.display());
    }
    Ok(Config::load(&path)?)
}

/// The newest checkpoint of a stage that verifies, or an error naming the folder.
pub fn latest_checkpoint(run: &Path, stage: &str) -> Result<(u64, PathBuf)> {
    let dir = run.join("checkpoints").join(stage);
    checkpoint::latest_valid(&dir, |w| eprintln!("warning: {w}")).ok_or_else(|| {
        anyhow!("{}: no valid {stage} checkpoint (train the run first with `dtamp calvin-train`)", dir.display())
    })
}

/// The networks a run trained: its network configuration (the run's `nn.toml`, or `train.nn` for
/// runs without a copy) with its method's changes, and its state normaliser.
pub fn run_networks(run: &Path, cfg: &Config) -> Result<(NnConfig, MinMaxNormalizer)> {
    let nn_file = run.join(NN_CONFIG_FILE);
    let base = if nn_file.exists() { NnConfig::load(&nn_file)? } else { nn_config(cfg)? };
    let nn = cfg.train.method.networks(&base);
    let norm_file = run.join(STATE_NORMALIZER_FILE);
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
    let (_, ckpt) = latest_checkpoint(run, "dtamp")?;
    let mut dtamp = checkpoint::load_model(Dtamp::new(nn, device), &ckpt)?;
    let planner_dir = run.join("checkpoints").join(PLANNER_STAGE);
    if let Some((_, p)) = checkpoint::latest_valid(&planner_dir, |w| eprintln!("warning: {w}")) {
        dtamp.planner = checkpoint::load_model(dtamp.planner, &p)?;
    }
    Ok(dtamp)
}

/// The checkpoint folder (under `checkpoints/`) of the planner-only stage.
pub const PLANNER_STAGE: &str = "planner";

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
        let (_, lmp_ckpt) = latest_checkpoint(run, "lmp")?;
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
    let (_, lmp_ckpt) = latest_checkpoint(run, "lmp")?;
    let lmp = checkpoint::load_model(Lmp::new(&nn, device), &lmp_ckpt)?;
    Ok((cfg, LmpPolicy { nn, lmp, state_norm, device: device.clone() }))
}
