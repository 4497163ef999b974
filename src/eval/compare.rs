//! `dtamp compare`: one table of success per number of tasks for several evaluation reports, side
//! by side. Reports of the same agent on runs that differ only by a `-s<seed>` suffix are one
//! method: their per-seed success rates give mean ± std (sample std, as the paper reports), and
//! their pooled rollouts a 95 % Wilson interval. Every number comes from the per-rollout records.

use super::report::{mean, tasks_done, tasks_label, wilson};
use crate::util::atomic_write;
use crate::viz::plot::{BarGroup, Chart, save_chart};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Deserialize)]
struct RolloutLite {
    n_tasks: u32,
    success: bool,
    steps: usize,
    #[serde(default)]
    tasks: Vec<String>,
    #[serde(default)]
    completed: Vec<String>,
}

#[derive(Debug, Clone, Deserialize)]
struct ReportLite {
    agent: String,
    run: String,
    seed: u64,
    rollouts: Vec<RolloutLite>,
}

/// One method's numbers for one number of tasks.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Cell {
    pub n_tasks: u32,
    /// Per-report success rates (one per seed).
    pub per_seed: Vec<f64>,
    pub mean: f64,
    /// Sample standard deviation over seeds (0 with one seed).
    pub std: f64,
    pub rollouts: usize,
    pub successes: usize,
    /// 95 % Wilson interval of the pooled rollouts.
    pub ci95: (f64, f64),
    /// Mean steps over the pooled rollouts.
    pub avg_len: f64,
    /// Mean share of the chain's tasks holding at the end, over the pooled rollouts (partial credit).
    pub tasks_done: f64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Method {
    /// "agent · run" with the seed suffix removed.
    pub label: String,
    pub seeds: Vec<u64>,
    pub reports: Vec<String>,
    pub cells: Vec<Cell>,
}

impl Method {
    /// The cell for `n` tasks, if this method was evaluated on such chains.
    pub fn cell(&self, n: u32) -> Option<&Cell> {
        self.cells.iter().find(|c| c.n_tasks == n)
    }
}

/// `runs/x-s2` → `runs/x`.
fn strip_seed(run: &str) -> &str {
    match run.rfind("-s") {
        Some(i) if i + 2 < run.len() && run[i + 2..].bytes().all(|b| b.is_ascii_digit()) => &run[..i],
        _ => run,
    }
}

/// The report.json behind a path: the file itself, a report folder, or a run (its `eval/`).
pub fn report_path(p: &Path) -> PathBuf {
    if p.is_file() {
        p.to_path_buf()
    } else if p.join("report.json").exists() {
        p.join("report.json")
    } else {
        crate::run::RunDir::new(p).eval().join("report.json")
    }
}

fn load(p: &Path) -> Result<ReportLite> {
    let path = report_path(p);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("{}: no evaluation report (run `dtamp evaluate` first)", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not an evaluation report", path.display()))
}

/// Groups the reports into methods and computes their cells.
pub fn compare(paths: &[PathBuf]) -> Result<Vec<Method>> {
    if paths.is_empty() {
        bail!("compare needs at least one run or report");
    }
    let mut groups: BTreeMap<String, Vec<(String, ReportLite)>> = BTreeMap::new();
    let mut seen: Vec<PathBuf> = Vec::new();
    for p in paths {
        // One report given twice would count as two seeds.
        let file = report_path(p);
        let key = file.canonicalize().unwrap_or_else(|_| file.clone());
        if seen.contains(&key) {
            bail!("{} is given twice: each run or report counts once (as one seed)", file.display());
        }
        seen.push(key);
        let r = load(p)?;
        let run_name = Path::new(strip_seed(&r.run)).file_name().map(|s| s.to_string_lossy().into_owned());
        let label = format!("{} · {}", r.agent, run_name.unwrap_or_else(|| r.run.clone()));
        groups.entry(label).or_default().push((report_path(p).display().to_string(), r));
    }
    Ok(groups
        .into_iter()
        .map(|(label, reports)| {
            let mut counts: Vec<u32> = reports.iter().flat_map(|(_, r)| r.rollouts.iter().map(|x| x.n_tasks)).collect();
            counts.sort_unstable();
            counts.dedup();
            let cells = counts
                .iter()
                .map(|&n| {
                    let per_seed: Vec<f64> = reports
                        .iter()
                        .filter_map(|(_, r)| {
                            let rs: Vec<_> = r.rollouts.iter().filter(|x| x.n_tasks == n).collect();
                            (!rs.is_empty()).then(|| rs.iter().filter(|x| x.success).count() as f64 / rs.len() as f64)
                        })
                        .collect();
                    let all: Vec<&RolloutLite> =
                        reports.iter().flat_map(|(_, r)| r.rollouts.iter().filter(|x| x.n_tasks == n)).collect();
                    let k = all.iter().filter(|x| x.success).count();
                    let seed_mean = mean(per_seed.iter().copied());
                    let std = if per_seed.len() > 1 {
                        (per_seed.iter().map(|v| (v - seed_mean).powi(2)).sum::<f64>() / (per_seed.len() - 1) as f64)
                            .sqrt()
                    } else {
                        0.0
                    };
                    Cell {
                        n_tasks: n,
                        per_seed,
                        mean: seed_mean,
                        std,
                        rollouts: all.len(),
                        successes: k,
                        ci95: wilson(k, all.len()),
                        avg_len: mean(all.iter().map(|x| x.steps as f64)),
                        tasks_done: mean(all.iter().map(|x| tasks_done(&x.tasks, &x.completed, x.success))),
                    }
                })
                .collect();
            let mut seeds: Vec<u64> = reports.iter().map(|(_, r)| r.seed).collect();
            seeds.sort_unstable();
            Method { label, seeds, reports: reports.into_iter().map(|(p, _)| p).collect(), cells }
        })
        .collect())
}

/// A table header: the `first` columns, then one column per number of tasks.
fn header(first: &[&str], counts: &[u32]) -> String {
    let mut s = format!("| {} |", first.join(" | "));
    for n in counts {
        s += &format!(" {} |", tasks_label(*n));
    }
    format!("{s}\n|{}\n", "---|".repeat(first.len() + counts.len()))
}

/// The Markdown tables: success (one row per method, one column per number of tasks), then the
/// share of the chains' tasks done (partial credit).
pub fn markdown(methods: &[Method]) -> String {
    let mut counts: Vec<u32> = methods.iter().flat_map(|m| m.cells.iter().map(|c| c.n_tasks)).collect();
    counts.sort_unstable();
    counts.dedup();
    let mut s = header(&["method", "seeds"], &counts);
    for m in methods {
        s += &format!("| {} | {} |", m.label, m.seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", "));
        for &n in &counts {
            s += &match m.cell(n) {
                Some(c) if m.seeds.len() > 1 => {
                    format!(" {:.1} ± {:.1} % ({} rollouts) |", 100.0 * c.mean, 100.0 * c.std, c.rollouts)
                }
                Some(c) => format!(
                    " {:.1} % [{:.1}, {:.1}] ({} rollouts) |",
                    100.0 * c.mean,
                    100.0 * c.ci95.0,
                    100.0 * c.ci95.1,
                    c.rollouts
                ),
                None => " – |".to_string(),
            };
        }
        s += "\n";
    }
    s += "\nShare of the chain's tasks holding at the end (partial credit, pooled rollouts):\n\n";
    s += &header(&["method"], &counts);
    for m in methods {
        s += &format!("| {} |", m.label);
        for &n in &counts {
            s += &m.cell(n).map_or(" – |".into(), |c| format!(" {:.1} % |", 100.0 * c.tasks_done));
        }
        s += "\n";
    }
    s
}

/// Writes compare.md, compare.json and compare.png into `out`.
pub fn write(methods: &[Method], out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let md = format!(
        "# Comparison\n\nSuccess per number of tasks: mean ± sample std over seeds when a method has several, \
         else the rate with its 95 % Wilson interval.\n\n{}",
        markdown(methods)
    );
    atomic_write(&out.join("compare.md"), md.as_bytes())?;
    atomic_write(&out.join("compare.json"), serde_json::to_string_pretty(methods)?.as_bytes())?;
    let mut counts: Vec<u32> = methods.iter().flat_map(|m| m.cells.iter().map(|c| c.n_tasks)).collect();
    counts.sort_unstable();
    counts.dedup();
    let groups: Vec<BarGroup> = counts
        .iter()
        .map(|&n| {
            let bars = methods
                .iter()
                .filter_map(|m| m.cell(n).map(|c| (m, c)))
                .map(|(m, c)| {
                    let err = if m.seeds.len() > 1 { c.std } else { (c.ci95.1 - c.ci95.0) / 2.0 };
                    (m.label.clone(), 100.0 * c.mean, 100.0 * err)
                })
                .collect();
            (tasks_label(n), bars)
        })
        .collect();
    save_chart(&out.join("compare.png"), "Success rate", "goal chain", "success %", Chart::Bars(&groups), [900, 450])
}
