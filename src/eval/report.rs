//! Evaluation reports: success per number of tasks with 95 % Wilson intervals, per task, average
//! episode length, planning and per-step latency; `report.md`, `report.json` and PNG charts.
//! Every number is computed from the per-rollout records, which `report.json` also holds.

use super::rollout::RolloutRecord;
use crate::agent::milestones::{Switch, SwitchCause};
use crate::util::atomic_write;
use crate::viz::plot::{BarGroup, Chart, save_chart};
use anyhow::{Context, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// The paper's Table 3 (CALVIN, 1000 rollouts × 3 seeds): success % for 1, 2, 3 tasks.
pub const PAPER_TABLE3: [(&str, [f64; 3]); 6] = [
    ("CQL+HER", [58.0, 2.4, 0.0]),
    ("LMP", [61.4, 2.7, 0.0]),
    ("RIL", [66.2, 13.3, 0.0]),
    ("TACO-RL", [80.3, 27.0, 0.4]),
    ("DTAMP", [82.4, 52.4, 29.7]),
    ("DTAMP+Replanning", [87.4, 62.6, 38.1]),
];

/// "1 task", "2 tasks", …
pub fn tasks_label(n: u32) -> String {
    format!("{n} task{}", if n == 1 { "" } else { "s" })
}

/// Share of a chain's target tasks that hold at the end of a rollout (partial credit on chains;
/// 1 for a success). Records without task names (hand-made ones) count their success flag.
pub fn tasks_done(tasks: &[String], completed: &[String], success: bool) -> f64 {
    if success || tasks.is_empty() {
        return success as u8 as f64;
    }
    tasks.iter().filter(|t| completed.contains(t)).count() as f64 / tasks.len() as f64
}

/// 95 % Wilson score interval of `k` successes in `n` trials (z = 1.96), as fractions.
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (z, n_f) = (1.959_963_984_540_054_f64, n as f64);
    let p = k as f64 / n_f;
    let denom = 1.0 + z * z / n_f;
    let centre = (p + z * z / (2.0 * n_f)) / denom;
    let half = z * (p * (1.0 - p) / n_f + z * z / (4.0 * n_f * n_f)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Rate {
    pub rollouts: usize,
    pub successes: usize,
    /// successes / rollouts
    pub rate: f64,
    /// 95 % Wilson interval
    pub ci95: (f64, f64),
}

impl Rate {
    fn of(k: usize, n: usize) -> Rate {
        Rate { rollouts: n, successes: k, rate: if n > 0 { k as f64 / n as f64 } else { 0.0 }, ci95: wilson(k, n) }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct TaskCountSummary {
    pub n_tasks: u32,
    #[serde(flatten)]
    pub rate: Rate,
    /// Mean steps per rollout (successes end early).
    pub avg_len: f64,
    /// Mean steps to the goal over the successful rollouts (0 without successes; paper Table 4).
    pub avg_success_len: f64,
    /// Mean share of the chain's tasks holding at the end ([`tasks_done`]; equals the success rate
    /// for one task).
    pub tasks_done: f64,
    pub horizon: usize,
}

/// How the agent moved between its milestones (planning agents only).
#[derive(Debug, Clone, Serialize)]
pub struct MilestoneSummary {
    pub reached: usize,
    pub timeouts: usize,
    /// Median closest approach ‖g(s) − g_k‖² to a milestone dropped after τ_lim (compare with δ).
    pub median_closest_timeout: Option<f64>,
}

/// One task's line of the one-task table (all 34 tasks, also those without pairs).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TaskRow {
    pub task: String,
    pub pairs: usize,
    pub successes: usize,
    pub rate: f64,
    /// Fewer than `FEW_PAIRS` pairs: the rate says little.
    pub few: bool,
}

/// A task with fewer one-task pairs than this is flagged in the per-task table.
pub const FEW_PAIRS: usize = 5;

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub agent: String,
    pub run: String,
    pub dataset: String,
    /// Whether `dataset` is not the run's own (held-out evaluation, `--pairs-from`).
    pub held_out: bool,
    /// The observation mode of the agent's networks ("rgb" or "state"; absent for trivial agents).
    pub obs: Option<String>,
    pub seed: u64,
    /// The `[eval]` settings used.
    pub eval: crate::config::EvalConfig,
    pub by_tasks: Vec<TaskCountSummary>,
    /// Per target task: rollouts that asked for it, and how often it held at the end.
    pub by_task: BTreeMap<String, Rate>,
    /// One-task pairs per task, every one of the 34 tasks in task order.
    pub one_task: Vec<TaskRow>,
    /// Mean planning time per plan (ms) and plans per rollout.
    pub plan_ms: f64,
    pub plans_per_rollout: f64,
    /// Mean agent time per step (ms), and simulator worker time per step (ms).
    pub act_ms: f64,
    pub sim_ms: f64,
    /// Rollouts the simulator stopped (counted as failures).
    pub sim_errors: usize,
    /// Milestone switches (`None` for agents without milestones).
    pub milestones: Option<MilestoneSummary>,
    pub wall_s: f64,
    pub rollouts: Vec<RolloutRecord>,
}

/// Mean of the values (0 for none).
pub(super) fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n > 0 { s / n as f64 } else { 0.0 }
}

impl Report {
    pub fn new(
        agent: &str,
        run: &str,
        dataset: &str,
        seed: u64,
        eval: &crate::config::EvalConfig,
        rollouts: Vec<RolloutRecord>,
        wall_s: f64,
    ) -> Report {
        let mut counts: Vec<u32> = rollouts.iter().map(|r| r.n_tasks).collect();
        counts.sort_unstable();
        counts.dedup();
        let by_tasks = counts
            .iter()
            .map(|&n| {
                let rs: Vec<&RolloutRecord> = rollouts.iter().filter(|r| r.n_tasks == n).collect();
                TaskCountSummary {
                    n_tasks: n,
                    rate: Rate::of(rs.iter().filter(|r| r.success).count(), rs.len()),
                    avg_len: mean(rs.iter().map(|r| r.steps as f64)),
                    avg_success_len: mean(rs.iter().filter(|r| r.success).map(|r| r.steps as f64)),
                    tasks_done: mean(rs.iter().map(|r| tasks_done(&r.tasks, &r.completed, r.success))),
                    horizon: rs.first().map(|r| r.horizon).unwrap_or(0),
                }
            })
            .collect();
        let mut tally: BTreeMap<String, (usize, usize)> = BTreeMap::new();
        for r in &rollouts {
            for t in &r.tasks {
                let e = tally.entry(t.clone()).or_default();
                e.1 += 1;
                e.0 += r.completed.contains(t) as usize;
            }
        }
        let switches: Vec<&Switch> = rollouts.iter().flat_map(|r| &r.switches).collect();
        let milestones = (!switches.is_empty()).then(|| {
            let mut closest: Vec<f64> = switches
                .iter()
                .filter(|s| s.cause == SwitchCause::Timeout && s.closest.is_finite())
                .map(|s| s.closest as f64)
                .collect();
            closest.sort_by(f64::total_cmp);
            MilestoneSummary {
                reached: switches.iter().filter(|s| s.cause == SwitchCause::Reached).count(),
                timeouts: switches.iter().filter(|s| s.cause == SwitchCause::Timeout).count(),
                median_closest_timeout: closest.get(closest.len() / 2).copied(),
            }
        });
        let one_task = crate::sim::tasks::TASKS
            .iter()
            .map(|t| {
                let rs: Vec<&RolloutRecord> = rollouts
                    .iter()
                    .filter(|r| r.n_tasks == 1 && r.tasks.first().is_some_and(|n| n == t.name))
                    .collect();
                let k = rs.iter().filter(|r| r.success).count();
                TaskRow {
                    task: t.name.to_string(),
                    pairs: rs.len(),
                    successes: k,
                    rate: if rs.is_empty() { 0.0 } else { k as f64 / rs.len() as f64 },
                    few: rs.len() < FEW_PAIRS,
                }
            })
            .collect();
        let plans: usize = rollouts.iter().map(|r| r.plans).sum();
        let plan_s: f64 = rollouts.iter().map(|r| r.plan_s).sum();
        let steps: usize = rollouts.iter().map(|r| r.steps).sum::<usize>().max(1);
        Report {
            agent: agent.to_string(),
            run: run.to_string(),
            dataset: dataset.to_string(),
            held_out: false,
            obs: None,
            seed,
            eval: eval.clone(),
            by_tasks,
            by_task: tally.into_iter().map(|(k, (s, n))| (k, Rate::of(s, n))).collect(),
            one_task,
            plan_ms: if plans > 0 { 1e3 * plan_s / plans as f64 } else { 0.0 },
            plans_per_rollout: plans as f64 / rollouts.len().max(1) as f64,
            act_ms: rollouts.iter().map(|r| r.act_ms * r.steps as f64).sum::<f64>() / steps as f64,
            sim_ms: rollouts.iter().map(|r| r.sim_ms * r.steps as f64).sum::<f64>() / steps as f64,
            sim_errors: rollouts.iter().filter(|r| r.error.is_some()).count(),
            milestones,
            wall_s,
            rollouts,
        }
    }

    /// The Markdown report.
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "# Evaluation: {}\n\nProtocol `{}`{}, run `{}`, dataset `{}`{}, seed {}, milestone rule `{:?}`, sampler \
             `{:?}`, δ = {}, τ_lim = {}, skill duration {}.\n\n## Success by number of tasks\n\n\
             | tasks | rollouts | success | 95 % CI | tasks done ¹ | avg. length | steps to goal (successes) | \
             horizon |\n|---|---|---|---|---|---|---|---|\n",
            self.agent,
            self.eval.protocol.name(),
            if self.eval.protocol == crate::config::Protocol::Windows {
                " (one pair per skill window and number of tasks: every rollout its own event)"
            } else {
                " (pairs from every start frame: rollouts of one task event are correlated, the interval is optimistic)"
            },
            self.run,
            self.dataset,
            if self.held_out { " (held out)" } else { "" },
            self.seed,
            self.eval.milestone_rule,
            self.eval.sampler,
            self.eval.delta,
            self.eval.tau_lim,
            self.eval.skill_duration
        );
        for t in &self.by_tasks {
            s += &format!(
                "| {} | {} | {:.1} % | {:.1}–{:.1} % | {:.1} % | {:.1} | {:.1} | {} |\n",
                t.n_tasks,
                t.rate.rollouts,
                100.0 * t.rate.rate,
                100.0 * t.rate.ci95.0,
                100.0 * t.rate.ci95.1,
                100.0 * t.tasks_done,
                t.avg_len,
                t.avg_success_len,
                t.horizon
            );
        }
        s += "\n¹ mean share of the chain's target tasks that hold at the last step (partial credit).\n";
        s += &format!(
            "\nPlanning: {:.1} ms per plan, {:.2} plans per rollout. Agent: {:.2} ms per step; simulator: {:.2} ms \
             per step (worker time). Wall time {:.0} s. Simulator failures: {}.\n",
            self.plan_ms, self.plans_per_rollout, self.act_ms, self.sim_ms, self.wall_s, self.sim_errors
        );
        if let Some(m) = &self.milestones {
            s += &format!(
                "\nMilestones: {} reached within δ, {} dropped after τ_lim; median closest approach to a dropped \
                 milestone ‖g(s) − g_k‖² = {} (δ = {}).\n",
                m.reached,
                m.timeouts,
                m.median_closest_timeout.map_or("–".into(), |d| format!("{d:.3}")),
                self.eval.delta
            );
        }
        s += "\n## For reference: the paper's Table 3 (CALVIN, a different environment)\n\n\
              These are PyBullet CALVIN numbers from the paper (1000 rollouts × 3 seeds), not results in our \
              MuJoCo scene.\n\n| method | 1 task | 2 tasks | 3 tasks |\n|---|---|---|---|\n";
        for (name, v) in PAPER_TABLE3 {
            s += &format!("| {name} | {:.1} % | {:.1} % | {:.1} % |\n", v[0], v[1], v[2]);
        }
        if self.one_task.iter().any(|r| r.pairs > 0) {
            s += &format!(
                "\n## One-task pairs per task\n\nAll 34 tasks; † marks tasks with fewer than {FEW_PAIRS} pairs.\n\n\
                 | task | pairs | successes | success |\n|---|---|---|---|\n"
            );
            for r in &self.one_task {
                s += &format!(
                    "| {}{} | {} | {} | {} |\n",
                    r.task,
                    if r.few { " †" } else { "" },
                    r.pairs,
                    r.successes,
                    if r.pairs > 0 { format!("{:.0} %", 100.0 * r.rate) } else { "–".into() }
                );
            }
        }
        s += "\n## Success per target task\n\n| task | rollouts | held at the end |\n|---|---|---|\n";
        for (name, r) in &self.by_task {
            s += &format!("| {name} | {} | {:.0} % |\n", r.rollouts, 100.0 * r.rate);
        }
        s
    }

    /// Writes report.md, report.json and the charts into `dir`.
    pub fn write(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        atomic_write(&dir.join("report.md"), self.markdown().as_bytes())?;
        atomic_write(&dir.join("report.json"), serde_json::to_string_pretty(self)?.as_bytes())?;
        let groups: Vec<BarGroup> = self
            .by_tasks
            .iter()
            .map(|t| {
                let paper = PAPER_TABLE3[4].1[(t.n_tasks as usize - 1).min(2)];
                let half = 50.0 * (t.rate.ci95.1 - t.rate.ci95.0);
                (
                    tasks_label(t.n_tasks),
                    vec![
                        (format!("{} (ours)", self.agent), 100.0 * t.rate.rate, half),
                        ("DTAMP, paper (CALVIN)".to_string(), paper, 0.0),
                    ],
                )
            })
            .collect();
        save_chart(
            &dir.join("success.png"),
            "Success rate",
            "goal chain",
            "success %",
            Chart::Bars(&groups),
            [720, 420],
        )?;
        let tasks: Vec<BarGroup> = self
            .by_task
            .iter()
            .map(|(k, r)| (k.replace('_', " "), vec![("held at the end".to_string(), 100.0 * r.rate, 0.0)]))
            .collect();
        if !tasks.is_empty() {
            save_chart(
                &dir.join("success_by_task.png"),
                "Success per target task",
                "task",
                "%",
                Chart::Bars(&tasks),
                [1400, 500],
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_matches_known_values() {
        // 8 of 10: the textbook Wilson interval is (0.490, 0.943).
        let (lo, hi) = wilson(8, 10);
        assert!((lo - 0.4902).abs() < 1e-3 && (hi - 0.9433).abs() < 1e-3, "{lo} {hi}");
        let (lo, hi) = wilson(0, 20);
        assert!(lo.abs() < 1e-12, "{lo}");
        assert!((hi - 0.1611).abs() < 1e-3, "{hi}");
        assert_eq!(wilson(5, 5).1, 1.0);
    }

    #[test]
    fn tasks_done_gives_partial_credit_for_the_chain() {
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let chain = names(&["open_drawer", "turn_on_led", "lift_red_block_table"]);
        assert_eq!(tasks_done(&chain, &names(&[]), false), 0.0);
        assert!((tasks_done(&chain, &names(&["turn_on_led"]), false) - 1.0 / 3.0).abs() < 1e-12);
        // A completed task that is not a target earns nothing.
        assert!((tasks_done(&chain, &names(&["open_drawer", "close_drawer"]), false) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(tasks_done(&chain, &chain, true), 1.0);
        assert_eq!(tasks_done(&[], &[], true), 1.0);
    }
}
