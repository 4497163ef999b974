//! A finished (or interrupted) training run on disk, `runs/<name>/`: its configuration copy, the
//! latest valid LMP and DTAMP checkpoints and the state normaliser, loaded for inference.

use crate::agent::dtamp::DtampPolicy;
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

/// Loads the trained DTAMP networks and the frozen skill decoder of a run (inference copies).
pub fn load_policy(run: &Path, device: &Device) -> Result<(Config, DtampPolicy)> {
    let cfg = run_config(run)?;
    // The network configuration the run was trained with (runs without a copy: `train.nn`).
    let nn_file = run.join(NN_CONFIG_FILE);
    let nn = if nn_file.exists() { NnConfig::load(&nn_file)? } else { nn_config(&cfg)? };
    let (_, lmp_ckpt) = latest_checkpoint(run, "lmp")?;
    let (_, dtamp_ckpt) = latest_checkpoint(run, "dtamp")?;
    let lmp = checkpoint::load_model(Lmp::new(&nn, device), &lmp_ckpt)?;
    let dtamp = checkpoint::load_model(Dtamp::new(&nn, device), &dtamp_ckpt)?;
    let norm_file = run.join(STATE_NORMALIZER_FILE);
    let state_norm: MinMaxNormalizer = match std::fs::read_to_string(&norm_file) {
        Ok(text) => serde_json::from_str(&text).with_context(|| format!("reading {}", norm_file.display()))?,
        Err(_) if nn.obs == crate::nn::config::ObsMode::Rgb => {
            MinMaxNormalizer { min: vec![0.0; nn.state_dim], max: vec![0.0; nn.state_dim] }
        }
        Err(e) => bail!("{}: {e} (state-mode runs need their normaliser)", norm_file.display()),
    };
    let policy = DtampPolicy { dtamp, skill_decoder: lmp.decoder, state_norm, device: device.clone(), nn };
    Ok((cfg, policy))
}
