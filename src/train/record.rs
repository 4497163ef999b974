//! `runs/<run>/run.json`: how a run was started (training seed, method, dataset, borrowed LMP stage).
//! `--resume` checks the seed against it (a resumed stage under another seed would silently train on
//! other batches), and `--lmp-from` checks the source run's seed.

use crate::config::Config;
use crate::util::atomic_write;
use anyhow::{Context, Result, bail};
use std::path::Path;

/// The seed recorded in `run_dir/run.json`; `None` for a run from before run records.
pub fn recorded_seed(run_dir: &Path) -> Result<Option<u64>> {
    Ok(read(run_dir)?.and_then(|v| v["seed"].as_u64()))
}

fn read(run_dir: &Path) -> Result<Option<serde_json::Value>> {
    let path = crate::run::RunDir::new(run_dir).record();
    let Ok(text) = std::fs::read_to_string(&path) else { return Ok(None) };
    Ok(Some(serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?))
}

/// Refuses `--resume` under another seed than the run was started with.
pub fn check_resume_seed(run_dir: &Path, seed: u64) -> Result<()> {
    match recorded_seed(run_dir)? {
        Some(theirs) if theirs != seed => bail!(
            "{}: the run was trained with seed {theirs}; resume it with --seed {theirs}, not --seed {seed}",
            crate::run::RunDir::new(run_dir).record().display()
        ),
        _ => Ok(()),
    }
}

/// Writes `run.json`. A resumed run keeps the borrowed stage its record names when `lmp_from` is
/// not given again.
pub fn write(run_dir: &Path, seed: u64, cfg: &Config, lmp_from: Option<&Path>) -> Result<()> {
    let previous = read(run_dir)?.and_then(|v| v["lmp_from"].as_str().map(String::from));
    let record = serde_json::json!({
        "seed": seed,
        "method": cfg.train.method.name(),
        "dataset": cfg.train.dataset,
        "lmp_from": lmp_from.map(|p| p.display().to_string()).or(previous),
    });
    atomic_write(&crate::run::RunDir::new(run_dir).record(), serde_json::to_string_pretty(&record)?.as_bytes())
}
