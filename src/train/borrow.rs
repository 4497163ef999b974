//! `calvin-train --lmp-from RUN`: a run borrows the finished Play-LMP stage of another run instead of
//! training it again.
//!
//! The LMP stage (pretraining plus skill labels) does not depend on the DTAMP method, so the ablations
//! of one seed (DTAMP, −Recon, −GCIL) can share one: the DTAMP stage reseeds libtorch and draws its
//! batches from its own (seed, stage, step) generators, so a run on a borrowed stage trains exactly as it
//! would after its own. Borrowing is refused unless the source's LMP stage is finished and was trained
//! with the same Play-LMP networks (`[lmp]`, `[perception]`, the top-level keys; the DTAMP networks may
//! differ), updates, dataset and seed; what was borrowed is recorded in the run's `run.json` ([`super::record`]).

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

/// The nn tables the Play-LMP stage is built from (besides the top-level keys).
const LMP_TABLES: [&str; 2] = ["lmp", "perception"];

/// Refuses a source whose LMP stage was trained differently from the one this run would train.
fn check_source(src: &Path, cfg: &Config, seed: u64) -> Result<()> {
    let src_cfg_path = RunDir::new(src).config();
    let src_cfg = Config::load(&src_cfg_path).with_context(|| format!("--lmp-from {}", src.display()))?;
    let ours = super::pipeline::nn_config_text(cfg)?;
    let nn_path = RunDir::new(src).nn_config();
    let theirs =
        std::fs::read_to_string(&nn_path).with_context(|| format!("--lmp-from: reading {}", nn_path.display()))?;
    // Only what the Play-LMP stage builds must match: its own table, the perception it reads
    // observations with, and the top-level keys (observation mode, sizes); the DTAMP networks
    // (actor, critics, U-Net, planner…) may differ.
    let differing = lmp_differences(&ours, &theirs).with_context(|| format!("--lmp-from: {}", nn_path.display()))?;
    if !differing.is_empty() {
        bail!(
            "--lmp-from {}: its Play-LMP networks differ from this run's (train.nn = {:?}) in [{}]",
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

/// The tables and top-level keys of two nn TOML texts that differ and that the Play-LMP stage reads.
fn lmp_differences(ours: &str, theirs: &str) -> Result<Vec<String>> {
    let root: toml::Table = toml::from_str(ours)?;
    Ok(differing_tables(ours, theirs)?
        .into_iter()
        .filter(|k| LMP_TABLES.contains(&k.as_str()) || !root.get(k).is_some_and(toml::Value::is_table))
        .collect())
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
    use super::{differing_tables, lmp_differences};

    #[test]
    fn differing_tables_names_the_sections_that_differ() {
        let a = "obs = \"rgb\"\n[lmp]\nlr = 1e-4\n[actor]\nhidden = [8]\n";
        let b = "obs = \"rgb\"\n[lmp]\nlr = 3e-4\n[actor]\nhidden = [8]\n[unet]\ndim = 4\n";
        assert_eq!(differing_tables(a, b).unwrap(), ["lmp", "unet"]);
        assert!(differing_tables(a, a).unwrap().is_empty());
    }

    #[test]
    fn only_the_play_lmp_networks_must_match() {
        let base =
            "obs = \"state\"\nstate_dim = 51\n[lmp]\nwindow = 16\n[perception]\nhidden = 256\n[unet]\ndim = 64\n";
        assert!(lmp_differences(base, base).unwrap().is_empty());
        // Another U-Net (a DTAMP network) may borrow the stage.
        assert!(lmp_differences(base, &base.replace("dim = 64", "dim = 32")).unwrap().is_empty());
        for (from, to, table) in [
            ("window = 16", "window = 8", "lmp"),
            ("hidden = 256", "hidden = 128", "perception"),
            ("51", "39", "state_dim"),
        ] {
            assert_eq!(lmp_differences(base, &base.replace(from, to)).unwrap(), vec![table.to_string()], "{from}");
        }
    }
}
