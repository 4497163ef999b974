//! The per-rollout journal of an evaluation (`<out>/rollouts.jsonl`): a key line naming what is
//! evaluated (agent, run and its checkpoints, dataset, seed, settings, the rollouts), then one
//! record per finished rollout, appended and flushed as each one ends. An evaluation that was
//! interrupted (killed, crashed, a full disk) and is started again with the same key skips the
//! rollouts already recorded; every agent draws its randomness per rollout (`agent::SlotRngs`),
//! so the resumed report is the one an uninterrupted evaluation writes. The journal is removed
//! once the report is written.

use super::rollout::{RolloutRecord, RolloutSpec};
use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

pub const JOURNAL_FILE: &str = "rollouts.jsonl";

/// What an evaluation's records belong to; two evaluations with the same key produce the same
/// records.
#[derive(Debug, Clone, serde::Serialize)]
pub struct JournalKey<'a> {
    pub label: &'a str,
    pub run: &'a str,
    /// Every checkpoint file of the run: (path, bytes, modification time in seconds), so that a
    /// run trained again is not mistaken for the one the records came from.
    pub checkpoints: Vec<(String, u64, u64)>,
    pub dataset: &'a str,
    pub seed: u64,
    pub eval: &'a crate::config::EvalConfig,
    pub random_action_prob: f64,
    /// (start, end, tasks, horizon) of every rollout, in order.
    pub rollouts: Vec<(usize, usize, u32, usize)>,
}

impl JournalKey<'_> {
    pub fn rollouts_of(specs: &[RolloutSpec]) -> Vec<(usize, usize, u32, usize)> {
        specs.iter().map(|s| (s.pair.start, s.pair.end, s.pair.n_tasks, s.horizon)).collect()
    }
}

/// The checkpoint files under `run`'s checkpoint folder (empty for no run).
pub fn checkpoint_files(run: Option<&Path>) -> Vec<(String, u64, u64)> {
    fn walk(dir: &Path, root: &Path, out: &mut Vec<(String, u64, u64)>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for e in entries.flatten() {
            let p = e.path();
            let Ok(m) = e.metadata() else { continue };
            if m.is_dir() {
                walk(&p, root, out);
            } else {
                let secs = m.modified().ok().and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok());
                let rel = p.strip_prefix(root).unwrap_or(&p).display().to_string();
                out.push((rel, m.len(), secs.map_or(0, |d| d.as_secs())));
            }
        }
    }
    let mut out = Vec::new();
    if let Some(run) = run {
        let root = crate::run::RunDir::new(run).checkpoints_root();
        walk(&root, &root, &mut out);
    }
    out.sort();
    out
}

#[derive(serde::Deserialize)]
struct Line {
    /// The rollout's index in the evaluation's rollout list.
    i: usize,
    record: RolloutRecord,
}

/// An open journal, appended to as rollouts finish.
pub struct Journal {
    path: PathBuf,
    file: std::fs::File,
}

impl Journal {
    /// Opens the journal at `path` for `key`: the records of a previous, interrupted evaluation with
    /// the same key (by rollout index), or none for a new journal. A journal of another evaluation
    /// is refused (its records are kept). A last line cut short by a crash is dropped.
    pub fn open(path: &Path, key: &JournalKey) -> Result<(Journal, BTreeMap<usize, RolloutRecord>)> {
        let key_line = serde_json::to_string(key)?;
        let mut done = BTreeMap::new();
        if let Ok(text) = std::fs::read_to_string(path) {
            let mut lines = text.split_inclusive('\n');
            let first = lines.next().unwrap_or("");
            if first.trim_end() != key_line {
                bail!(
                    "{}: holds the rollouts of another evaluation (other agent, run, checkpoints, dataset, seed or \
                     settings); delete it to start this one afresh, or choose another --out",
                    path.display()
                );
            }
            let mut good = first.len();
            for (n, line) in lines.enumerate() {
                match serde_json::from_str::<Line>(line.trim_end()) {
                    Ok(l) if line.ends_with('\n') => {
                        done.insert(l.i, l.record);
                        good += line.len();
                    }
                    // The last line of a killed evaluation may be incomplete: dropped below.
                    _ if good + line.len() == text.len() => break,
                    Err(e) => bail!("{}: line {}: {e}", path.display(), n + 2),
                    Ok(_) => unreachable!("only the last line can lack its newline"),
                }
            }
            if good < text.len() {
                let f =
                    std::fs::OpenOptions::new().write(true).open(path).with_context(|| path.display().to_string())?;
                f.set_len(good as u64).with_context(|| format!("{}: dropping a cut-off last line", path.display()))?;
            }
        } else {
            let mut f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
            writeln!(f, "{key_line}").with_context(|| format!("writing {}", path.display()))?;
            f.sync_data().with_context(|| format!("writing {}", path.display()))?;
        }
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .with_context(|| format!("opening {} to append", path.display()))?;
        Ok((Journal { path: path.to_path_buf(), file }, done))
    }

    /// Appends one finished rollout (its frames and plan are not kept: `RolloutRecord`'s serde skips them).
    pub fn append(&mut self, i: usize, record: &RolloutRecord) -> Result<()> {
        let line = serde_json::to_string(&serde_json::json!({ "i": i, "record": record }))?;
        writeln!(self.file, "{line}")
            .and_then(|_| self.file.sync_data())
            .with_context(|| format!("appending to {}", self.path.display()))
    }

    /// Removes the journal once its report is written.
    pub fn finish(self) -> Result<()> {
        std::fs::remove_file(&self.path).with_context(|| format!("removing {}", self.path.display()))
    }
}
