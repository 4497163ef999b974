//! `metrics.jsonl`: one JSON object per logged step (stage, step, losses, timings), appended and
//! flushed line by line so a crash loses nothing that was logged; PNG loss curves from it.
//! Every training row carries the stage's training time so far ([`TIME_KEY`]), which a resumed
//! stage continues from ([`MetricsLog::continue_stage`]).

use crate::util::atomic_write;
use crate::viz::plot::{Chart, Series, save_chart};
use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The key of a row's stage training time so far, in seconds, over every segment of a resumed run.
pub const TIME_KEY: &str = "time_s";

/// What a stage's rows held when it (re)started: its first and last logged total loss and its
/// training time so far (the last row's [`TIME_KEY`]; 0 without rows).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StagePast {
    pub first: Option<f64>,
    pub last: Option<f64>,
    pub seconds: f64,
}

pub struct MetricsLog {
    path: PathBuf,
    file: std::fs::File,
}

impl MetricsLog {
    /// Opens (appending) `runs/X/metrics.jsonl`.
    pub fn open(path: &Path) -> Result<MetricsLog> {
        Ok(MetricsLog { path: path.to_path_buf(), file: open_append(path)? })
    }

    /// Prepares `stage` to go on after update `step`: drops its rows logged after `step` (a segment
    /// stopped between two checkpoints logged updates that the resumed stage runs and logs again; a
    /// stage restarted from 0 drops them all) and a last line cut short by a crash, and returns what
    /// the stage's kept rows say. Any other unreadable line is an error naming it.
    pub fn continue_stage(&mut self, stage: &str, step: u64) -> Result<StagePast> {
        let text = std::fs::read_to_string(&self.path).with_context(|| format!("reading {}", self.path.display()))?;
        let n = text.lines().count();
        let mut kept = String::with_capacity(text.len());
        let mut dropped = false;
        let mut past = StagePast::default();
        for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let v: serde_json::Value = match serde_json::from_str(line) {
                Ok(v) => v,
                Err(_) if i + 1 == n && !text.ends_with('\n') => {
                    eprintln!("warning: {}: dropping its cut-off last line", self.path.display());
                    dropped = true;
                    continue;
                }
                Err(e) => bail!("{}: line {} is not JSON ({e})", self.path.display(), i + 1),
            };
            if v["stage"].as_str() == Some(stage) {
                if v["step"].as_u64().is_some_and(|s| s > step) {
                    dropped = true;
                    continue;
                }
                let total = v["total"].as_f64();
                past.first = past.first.or(total);
                past.last = total.or(past.last);
                past.seconds = v[TIME_KEY].as_f64().unwrap_or(past.seconds);
            }
            kept.push_str(line);
            kept.push('\n');
        }
        if dropped {
            atomic_write(&self.path, kept.as_bytes())?;
            self.file = open_append(&self.path)?;
        }
        Ok(past)
    }

    pub fn log(&mut self, stage: &str, step: u64, values: &[(&str, f64)]) -> Result<()> {
        let mut m = serde_json::Map::new();
        m.insert("stage".into(), stage.into());
        m.insert("step".into(), step.into());
        for (k, v) in values {
            m.insert(
                (*k).into(),
                serde_json::Number::from_f64(*v).map(serde_json::Value::Number).unwrap_or(serde_json::Value::Null),
            );
        }
        writeln!(self.file, "{}", serde_json::Value::Object(m))
            .with_context(|| format!("writing {}", self.path.display()))?;
        self.file.flush()?;
        Ok(())
    }
}

fn open_append(path: &Path) -> Result<std::fs::File> {
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))
}

/// Per-stage, per-key series of (step, value).
pub type MetricSeries = BTreeMap<String, BTreeMap<String, Vec<[f64; 2]>>>;

/// Reads `metrics.jsonl` into per-stage, per-key series of (step, value).
pub fn read(path: &Path) -> Result<MetricSeries> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = MetricSeries::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v: serde_json::Value =
            serde_json::from_str(line).with_context(|| format!("{}: line {} is not JSON", path.display(), i + 1))?;
        let stage = v["stage"].as_str().unwrap_or("?").to_string();
        let step = v["step"].as_f64().unwrap_or(0.0);
        if let Some(obj) = v.as_object() {
            for (k, x) in obj {
                if k != "stage"
                    && k != "step"
                    && let Some(x) = x.as_f64()
                {
                    out.entry(stage.clone()).or_default().entry(k.clone()).or_default().push([step, x]);
                }
            }
        }
    }
    Ok(out)
}

/// One PNG per stage with a curve per loss term (log10 of the value, so terms of different scale fit).
pub fn plot_losses(metrics: &Path, out_dir: &Path) -> Result<Vec<PathBuf>> {
    let data = read(metrics)?;
    let mut written = Vec::new();
    for (stage, keys) in data {
        let series: Vec<Series> = keys
            .iter()
            .filter(|(k, _)| !k.starts_with("time") && !k.ends_with("_s") && !k.starts_with("wait"))
            .map(|(k, pts)| Series {
                name: k.clone(),
                points: pts.iter().filter(|p| p[1] > 0.0).map(|p| [p[0], p[1].log10()]).collect(),
            })
            .filter(|s| !s.points.is_empty())
            .collect();
        if series.is_empty() {
            continue;
        }
        let path = out_dir.join(format!("loss_{stage}.png"));
        save_chart(&path, &format!("{stage}: losses"), "update", "log10(loss)", Chart::Lines(&series), [900, 560])?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_continued_stage_drops_the_rows_it_logs_again_and_reports_the_kept_ones() {
        let dir = std::env::temp_dir().join(format!("dtamp-metrics-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("metrics.jsonl");
        let _ = std::fs::remove_file(&path);
        let mut log = MetricsLog::open(&path).unwrap();
        for step in [4, 8, 12] {
            log.log("lmp", step, &[("total", 10.0 / step as f64), (TIME_KEY, step as f64)]).unwrap();
        }
        log.log("dtamp", 4, &[("total", 2.0), (TIME_KEY, 1.5)]).unwrap();
        log.log("dtamp", 8, &[("total", 1.0), (TIME_KEY, 3.0)]).unwrap();
        // A crash cut the last line short.
        std::fs::OpenOptions::new().append(true).open(&path).unwrap().write_all(b"{\"stage\":\"dt").unwrap();
        // The DTAMP stage resumes from its update-5 checkpoint: row 8 and the cut line go.
        let past = log.continue_stage("dtamp", 5).unwrap();
        assert_eq!(past, StagePast { first: Some(2.0), last: Some(2.0), seconds: 1.5 });
        log.log("dtamp", 8, &[("total", 0.5), (TIME_KEY, 3.5)]).unwrap();
        let m = read(&path).unwrap();
        assert_eq!(m["dtamp"]["total"], vec![[4.0, 2.0], [8.0, 0.5]], "one row per step, the new one last");
        assert_eq!(m["lmp"]["total"].len(), 3, "other stages' rows are kept");
        // A finished stage reports its rows and touches nothing.
        let before = std::fs::read(&path).unwrap();
        let past = log.continue_stage("lmp", 12).unwrap();
        assert_eq!(past, StagePast { first: Some(2.5), last: Some(10.0 / 12.0), seconds: 12.0 });
        assert_eq!(std::fs::read(&path).unwrap(), before);
        // A stage restarted from 0 (a planner on new encoders) loses its old rows.
        assert_eq!(log.continue_stage("lmp", 0).unwrap(), StagePast::default());
        assert!(!read(&path).unwrap().contains_key("lmp"));
        // A damaged line that is not the last one is an error naming file and line.
        std::fs::write(&path, "{\"stage\":\"lmp\",\"step\":4}\nnot json\n{\"stage\":\"lmp\",\"step\":8}\n").unwrap();
        let err = log.continue_stage("lmp", 4).unwrap_err().to_string();
        assert!(err.contains("metrics.jsonl") && err.contains("line 2"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
