//! `metrics.jsonl`: one JSON object per logged step (stage, step, losses, timings), appended and
//! flushed line by line so a crash loses nothing that was logged; PNG loss curves from it.

use crate::viz::plot::{Chart, Series, save_chart};
use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

pub struct MetricsLog {
    path: PathBuf,
    file: std::fs::File,
}

impl MetricsLog {
    /// Opens (appending) `runs/X/metrics.jsonl`.
    pub fn open(path: &Path) -> Result<MetricsLog> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("opening {}", path.display()))?;
        Ok(MetricsLog { path: path.to_path_buf(), file })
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
