//! Atomic, verifiable checkpoints: a checkpoint is a folder `step_NNNNNNNN/` holding the files its
//! writer produced plus `manifest.json` (size and FNV-1a hash of every file). It is written under a
//! `.tmp` name and renamed when complete, so a crash never leaves a checkpoint that looks complete;
//! a file truncated or damaged afterwards is caught by the manifest and the previous checkpoint is
//! used instead.

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
struct Manifest {
    files: BTreeMap<String, (u64, u64)>,
}

/// FNV-1a 64-bit hash of a byte slice.
/// The model file inside a checkpoint folder.
pub const MODEL_FILE: &str = "model.bpk";

/// The moving average of the weights beside them, when the stage keeps one (`train.planner_ema`):
/// what the agent plans with.
pub const EMA_FILE: &str = "ema.bpk";

/// Loads the weights of checkpoint `ckpt` into `model` (same architecture); errors name the file.
pub fn load_model<M: burn::module::Module>(model: M, ckpt: &Path) -> Result<M> {
    load_file(model, &ckpt.join(MODEL_FILE))
}

/// Loads weights from `file` into `model` (same architecture); errors name the file.
pub fn load_file<M: burn::module::Module>(model: M, file: &Path) -> Result<M> {
    model.try_load_file(file).map_err(|e| anyhow::anyhow!("{}: {e:?}", file.display()))
}

/// The moving average of the weights saved beside checkpoint `ckpt`'s (`EMA_FILE`), loaded into
/// `model`; `None` when the checkpoint has none.
pub fn load_average<M: burn::module::Module>(model: M, ckpt: &Path) -> Result<Option<M>> {
    let file = ckpt.join(EMA_FILE);
    if file.exists() { load_file(model, &file).map(Some) } else { Ok(None) }
}

pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

fn name(step: u64) -> String {
    format!("step_{step:08}")
}

/// Writes a checkpoint for `step` into `dir`: `write(tmp_folder)` creates the files. Keeps the
/// newest `keep` checkpoints and deletes older ones. Returns the checkpoint folder.
pub fn save(dir: &Path, step: u64, keep: usize, write: impl FnOnce(&Path) -> Result<()>) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let final_dir = dir.join(name(step));
    let tmp = dir.join(format!("{}.tmp", name(step)));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp)?;
    write(&tmp)?;
    let mut files = BTreeMap::new();
    for e in std::fs::read_dir(&tmp)? {
        let e = e?;
        let bytes = std::fs::read(e.path())?;
        files.insert(e.file_name().to_string_lossy().to_string(), (bytes.len() as u64, fnv1a(&bytes)));
    }
    std::fs::write(tmp.join("manifest.json"), serde_json::to_vec_pretty(&Manifest { files })?)?;
    if let Ok(f) = std::fs::File::open(&tmp) {
        let _ = f.sync_all();
    }
    let _ = std::fs::remove_dir_all(&final_dir);
    std::fs::rename(&tmp, &final_dir)
        .with_context(|| format!("renaming {} to {}", tmp.display(), final_dir.display()))?;
    let mut all = list(dir);
    all.sort_unstable();
    while all.len() > keep.max(1) {
        let (_, old) = all.remove(0);
        let _ = std::fs::remove_dir_all(old);
    }
    Ok(final_dir)
}

/// All complete checkpoint folders (step, path), unsorted.
pub fn list(dir: &Path) -> Vec<(u64, PathBuf)> {
    std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let n = e.file_name().to_string_lossy().to_string();
            let step = n.strip_prefix("step_")?.parse().ok()?;
            Some((step, e.path()))
        })
        .collect()
}

/// Checks a checkpoint folder against its manifest.
pub fn verify(ckpt: &Path) -> Result<()> {
    let m: Manifest = serde_json::from_slice(
        &std::fs::read(ckpt.join("manifest.json")).with_context(|| format!("{}: no manifest.json", ckpt.display()))?,
    )
    .with_context(|| format!("{}: unreadable manifest.json", ckpt.display()))?;
    for (file, (size, hash)) in &m.files {
        let p = ckpt.join(file);
        let bytes = std::fs::read(&p).with_context(|| format!("{}: missing", p.display()))?;
        if bytes.len() as u64 != *size {
            bail!("{}: {} bytes, the manifest says {size} (truncated?)", p.display(), bytes.len());
        }
        if fnv1a(&bytes) != *hash {
            bail!("{}: contents differ from the manifest (damaged)", p.display());
        }
    }
    Ok(())
}

/// The newest checkpoint that verifies; damaged ones are reported through `warn` and skipped.
pub fn latest_valid(dir: &Path, mut warn: impl FnMut(&str)) -> Option<(u64, PathBuf)> {
    let mut all = list(dir);
    all.sort_unstable_by_key(|x| std::cmp::Reverse(x.0));
    for (step, p) in all {
        match verify(&p) {
            Ok(()) => return Some((step, p)),
            Err(e) => warn(&format!("skipping checkpoint {}: {e:#}", p.display())),
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn save_verify_rotate_and_fall_back() {
        let dir = std::env::temp_dir().join(format!("dtamp-ckpt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        for step in [10u64, 20, 30] {
            save(&dir, step, 2, |d| Ok(std::fs::write(d.join("model.bin"), vec![step as u8; 1000])?)).unwrap();
        }
        let mut steps: Vec<u64> = list(&dir).into_iter().map(|x| x.0).collect();
        steps.sort_unstable();
        assert_eq!(steps, vec![20, 30], "only the newest two are kept");
        assert_eq!(latest_valid(&dir, |_| {}).unwrap().0, 30);
        // Truncate the newest: it is detected and the previous one is used.
        let f = dir.join("step_00000030/model.bin");
        std::fs::write(&f, vec![30u8; 400]).unwrap();
        let mut warnings = Vec::new();
        assert_eq!(latest_valid(&dir, |w| warnings.push(w.to_string())).unwrap().0, 20);
        assert!(warnings[0].contains("truncated"), "{warnings:?}");
        // A leftover .tmp folder (a crash mid-write) is never taken for a checkpoint.
        std::fs::create_dir_all(dir.join("step_00000040.tmp")).unwrap();
        assert_eq!(latest_valid(&dir, |_| {}).unwrap().0, 20);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
