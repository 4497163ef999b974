//! `calvin-train --lmp-from RUN`: a run borrows the finished Play-LMP stage of another run instead of
//! training it again.
//!
//! The LMP stage (pretraining plus skill labels) does not depend on the DTAMP method, so the ablations
//! of one seed (DTAMP, −Recon, −GCIL) can share one: the DTAMP stage reseeds libtorch and draws its
//! batches from its own (seed, stage, step) generators, so a run on a borrowed stage trains exactly as it
//! would after its own. Borrowing is refused unless the source's LMP stage is finished and was trained
//! with the same networks, updates, dataset and seed; what was borrowed is recorded in the run's `run.json` ([`super::record`]).

use super::checkpoint;
use crate::config::Config;
use crate::run::{RunDir, Stage};
use crate::util::atomic_write;
use anyhow::{Context, Result, bail};
use std::path::Path;

/// Copies the finished LMP checkpoint of run `src` into `run_dir/checkpoints/lmp/`, its skill labels
/// (`skills.bin`) into `run_dir` and its LMP metrics rows into
/// `run_dir/metrics.jsonl` (so the loss curve is complete). Call before the run's metrics log opens.
pub fn borrow_lmp(src: &Path, run_dir: &Path, cfg: &Config, seed: u64) -> Result<()> {
    check_source(src, cfg, seed)?;
    let steps = cfg.train.lmp_steps as u64;
    let Some((step, ckpt)) =
        checkpoint::latest_valid(&RunDir::new(src).checkpoints(Stage::Lmp), |w| eprintln!("warning: {w}"))
    else {
        bail!(
            "--lmp-from {}: no valid Play-LMP checkpoint in {}",
            src.display(),
            RunDir::new(src).checkpoints(Stage::Lmp).display()
        )
    };
    if step != steps {
        bail!(
            "--lmp-from {}: its Play-LMP stage stopped at update {step}, not train.lmp_steps = {steps} \
             (finish it with `calvin-train --resume` first)",
            src.display()
        );
    }
    let dest =
        RunDir::new(run_dir).checkpoints(Stage::Lmp).join(ckpt.file_name().expect("a checkpoint folder has a name"));
    copy_dir_atomic(&ckpt, &dest)?;

    // The labels carry the checkpoint's key, which the copy shares: they are reused unless stale.
    let skills = RunDir::new(src).skills();
    if skills.exists() {
        let bytes = std::fs::read(&skills).with_context(|| format!("reading {}", skills.display()))?;
        atomic_write(&RunDir::new(run_dir).skills(), &bytes)?;
    } else {
        eprintln!("note: {} is missing: the skills are labelled again from the borrowed LMP", skills.display());
    }

    let metrics = RunDir::new(src).metrics();
    let text = std::fs::read_to_string(&metrics).with_context(|| format!("reading {}", metrics.display()))?;
    let rows: String = text.lines().filter(|l| l.contains("\"stage\":\"lmp\"")).flat_map(|l| [l, "\n"]).collect();
    atomic_write(&RunDir::new(run_dir).metrics(), rows.as_bytes())?;
    println!("borrowed the Play-LMP stage of {} (update {step})", src.display());
    Ok(())
}

/// Refuses a source whose LMP stage was trained differently from the one this run would train.
fn check_source(src: &Path, cfg: &Config, seed: u64) -> Result<()> {
    let src_cfg_path = RunDir::new(src).config();
    let src_cfg = Config::load(&src_cfg_path).with_context(|| format!("--lmp-from {}", src.display()))?;
    let ours = super::pipeline::nn_config_text(cfg)?;
    let nn_path = RunDir::new(src).nn_config();
    let theirs =
        std::fs::read_to_string(&nn_path).with_context(|| format!("--lmp-from: reading {}", nn_path.display()))?;
    let differing = differing_tables(&ours, &theirs).with_context(|| format!("--lmp-from: {}", nn_path.display()))?;
    if !differing.is_empty() {
        bail!(
            "--lmp-from {}: its networks differ from this run's (train.nn = {:?}) in [{}]",
            nn_path.display(),
            cfg.train.nn,
            differing.join("], [")
        );
    }
    let (a, b) = (&src_cfg.train, &cfg.train);
    for (field, theirs, ours) in [
        ("train.lmp_steps", a.lmp_steps.to_string(), b.lmp_steps.to_string()),
        ("train.dataset", a.dataset.clone(), b.dataset.clone()),
        ("sim.random_action_prob", src_cfg.sim.random_action_prob.to_string(), cfg.sim.random_action_prob.to_string()),
    ] {
        if theirs != ours {
            bail!("--lmp-from {}: {field} = {theirs:?} there, {ours:?} here", src_cfg_path.display());
        }
    }
    match super::record::recorded_seed(src)? {
        Some(theirs) if theirs != seed => {
            bail!("--lmp-from {}: seed = {theirs} there, --seed {seed} here", RunDir::new(src).record().display())
        }
        Some(_) => {}
        None => eprintln!(
            "warning: {} is missing (a run from before run records): its seed cannot be checked, --seed {seed} is trusted",
            RunDir::new(src).record().display()
        ),
    }
    Ok(())
}

/// The top-level tables (and keys) of two TOML texts whose values differ.
pub(crate) fn differing_tables(a: &str, b: &str) -> Result<Vec<String>> {
    let a: toml::Table = toml::from_str(a)?;
    let b: toml::Table = toml::from_str(b)?;
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    Ok(keys.into_iter().filter(|k| a.get(*k) != b.get(*k)).cloned().collect())
}

/// Copies the files of folder `from` into `to` through a `.tmp` folder renamed when complete.
fn copy_dir_atomic(from: &Path, to: &Path) -> Result<()> {
    let tmp = to.with_extension("tmp");
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    for e in std::fs::read_dir(from).with_context(|| format!("reading {}", from.display()))? {
        let e = e?;
        std::fs::copy(e.path(), tmp.join(e.file_name()))
            .with_context(|| format!("copying {} into {}", e.path().display(), tmp.display()))?;
    }
    let _ = std::fs::remove_dir_all(to);
    std::fs::rename(&tmp, to).with_context(|| format!("renaming {} to {}", tmp.display(), to.display()))
}

#[cfg(test)]
mod tests {
    use super::differing_tables;

    #[test]
    fn differing_tables_names_the_sections_that_differ() {
        let a = "obs = \"rgb\"\n[lmp]\nlr = 1e-4\n[actor]\nhidden = [8]\n";
        let b = "obs = \"rgb\"\n[lmp]\nlr = 3e-4\n[actor]\nhidden = [8]\n[unet]\ndim = 4\n";
        assert_eq!(differing_tables(a, b).unwrap(), ["lmp", "unet"]);
        assert!(differing_tables(a, a).unwrap().is_empty());
    }
}
