//! `dtamp data-stats`: the numbers to check before training on a dataset — per action dimension
//! the share of exact zeros (over all frames and over the frames where the arm moves), the mean
//! |a|, the lag-1 autocorrelation and a histogram; task annotations per task and skill-window
//! durations per task. Computed from the action labels (`rel_actions`), the measured poses
//! (`robot_obs`) and the next-frame poses (`actions`).

use super::store::{Dataset, EpisodeData, StoreError, Window, WindowKind};
use crate::sim::tasks::TASKS;
use serde::Serialize;

/// Names of the seven action dimensions.
pub const DIMS: [&str; 7] = ["x", "y", "z", "roll", "pitch", "yaw", "gripper"];
/// A frame counts as moving when the TCP travels more than this to the next frame (m) …
pub const MOVING_POS: f64 = 0.001;
/// … or turns by more than this about some Euler axis (rad).
pub const MOVING_ORN: f64 = 0.01;
/// Histogram bins over [−1, 1].
pub const BINS: usize = 40;

/// Statistics of one action dimension.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DimStats {
    pub dim: String,
    /// Share of frames whose label is exactly 0.
    pub zero_all: f64,
    /// The same over the moving frames.
    pub zero_moving: f64,
    pub mean_abs: f64,
    /// Lag-1 autocorrelation within episodes (0 when the dimension is constant).
    pub autocorr: f64,
    /// Share of frames per bin of [−1, 1].
    pub histogram: Vec<f64>,
}

/// One task's annotations and skill windows.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TaskStats {
    pub task: String,
    /// Annotations in which the oracle found the task.
    pub annotated: usize,
    /// Windows in which the teleoperator attempted it, and those the oracle confirmed.
    pub attempts: usize,
    pub confirmed: usize,
    /// Mean and median length of the confirmed windows (frames).
    pub mean_len: f64,
    pub median_len: f64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DataStats {
    pub frames: usize,
    pub moving_frames: usize,
    pub dims: Vec<DimStats>,
    pub tasks: Vec<TaskStats>,
    /// Windows of the other kinds: put-downs and idle motions.
    pub put_downs: usize,
    pub idle: usize,
}

/// What the statistics read of one episode.
pub struct EpisodeView<'a> {
    pub rel_actions: &'a [[f64; 7]],
    pub robot_obs: &'a [[f64; 15]],
    /// The measured pose of the next frame (`actions[t][..6]`).
    pub next_pose: &'a [[f64; 7]],
    pub annotations: &'a [(usize, usize, u64)],
    pub windows: &'a [Window],
}

impl<'a> EpisodeView<'a> {
    pub fn of(ep: &'a EpisodeData) -> EpisodeView<'a> {
        EpisodeView {
            rel_actions: &ep.rel_actions,
            robot_obs: &ep.robot_obs,
            next_pose: &ep.actions,
            annotations: &ep.annotations,
            windows: &ep.windows,
        }
    }
}

/// Whether the arm moves between frame t (pose `o`) and t + 1 (pose `next`).
pub fn moving(o: &[f64; 15], next: &[f64; 7]) -> bool {
    let d: f64 = (0..3).map(|k| (next[k] - o[k]).powi(2)).sum::<f64>().sqrt();
    let turn = (3..6).map(|k| crate::sim::math::wrap_to_pi(next[k] - o[k]).abs()).fold(0.0, f64::max);
    d > MOVING_POS || turn > MOVING_ORN
}

pub fn compute(episodes: &[EpisodeView]) -> DataStats {
    let frames: usize = episodes.iter().map(|e| e.rel_actions.len()).sum();
    let mv: Vec<Vec<bool>> =
        episodes.iter().map(|e| e.robot_obs.iter().zip(e.next_pose).map(|(o, n)| moving(o, n)).collect()).collect();
    let moving_frames = mv.iter().flatten().filter(|&&m| m).count();
    let dims = (0..7)
        .map(|k| {
            let (mut zero, mut zero_mv, mut abs) = (0usize, 0usize, 0.0);
            let mut hist = vec![0usize; BINS];
            let (mut sxx, mut sxy, mut n_pairs, mut sx1, mut sy1, mut syy) = (0.0, 0.0, 0usize, 0.0, 0.0, 0.0);
            for (e, m) in episodes.iter().zip(&mv) {
                for (t, a) in e.rel_actions.iter().enumerate() {
                    let x = a[k];
                    zero += (x == 0.0) as usize;
                    zero_mv += (x == 0.0 && m[t]) as usize;
                    abs += x.abs();
                    let b = (((x.clamp(-1.0, 1.0) + 1.0) / 2.0 * BINS as f64) as usize).min(BINS - 1);
                    hist[b] += 1;
                    if let Some(next) = e.rel_actions.get(t + 1) {
                        let y = next[k];
                        sx1 += x;
                        sy1 += y;
                        sxx += x * x;
                        syy += y * y;
                        sxy += x * y;
                        n_pairs += 1;
                    }
                }
            }
            let autocorr = if n_pairs > 1 {
                let n = n_pairs as f64;
                let cov = sxy / n - (sx1 / n) * (sy1 / n);
                let vx = sxx / n - (sx1 / n).powi(2);
                let vy = syy / n - (sy1 / n).powi(2);
                if vx > 1e-15 && vy > 1e-15 { cov / (vx * vy).sqrt() } else { 0.0 }
            } else {
                0.0
            };
            let f = frames.max(1) as f64;
            DimStats {
                dim: DIMS[k].to_string(),
                zero_all: zero as f64 / f,
                zero_moving: zero_mv as f64 / moving_frames.max(1) as f64,
                mean_abs: abs / f,
                autocorr,
                histogram: hist.iter().map(|&c| c as f64 / f).collect(),
            }
        })
        .collect();
    let tasks = TASKS
        .iter()
        .map(|t| {
            let annotated = episodes.iter().flat_map(|e| e.annotations).filter(|a| a.2 >> t.id & 1 == 1).count();
            let windows: Vec<&Window> = episodes
                .iter()
                .flat_map(|e| e.windows)
                .filter(|w| w.kind == WindowKind::Task && w.task == Some(t.id))
                .collect();
            let mut lens: Vec<usize> = windows.iter().filter(|w| w.confirmed()).map(|w| w.end - w.start).collect();
            lens.sort_unstable();
            TaskStats {
                task: t.name.to_string(),
                annotated,
                attempts: windows.len(),
                confirmed: lens.len(),
                mean_len: if lens.is_empty() { 0.0 } else { lens.iter().sum::<usize>() as f64 / lens.len() as f64 },
                median_len: lens.get(lens.len() / 2).map_or(0.0, |&l| l as f64),
            }
        })
        .collect();
    let count = |k: WindowKind| episodes.iter().flat_map(|e| e.windows).filter(|w| w.kind == k).count();
    DataStats {
        frames,
        moving_frames,
        dims,
        tasks,
        put_downs: count(WindowKind::PutDown),
        idle: count(WindowKind::Idle),
    }
}

/// The statistics of every episode of a dataset (read one at a time).
pub fn of_dataset(ds: &Dataset) -> Result<DataStats, StoreError> {
    let eps: Vec<EpisodeData> =
        ds.meta.episodes.iter().map(|e| super::store::read_episode(&ds.dir, e.index)).collect::<Result<_, _>>()?;
    let views: Vec<EpisodeView> = eps.iter().map(EpisodeView::of).collect();
    Ok(compute(&views))
}

impl DataStats {
    /// The headline numbers in one line (what `collect` prints at the end).
    pub fn headline(&self) -> String {
        let z: Vec<String> = self.dims[..6].iter().map(|d| format!("{} {:.1}", d.dim, 100.0 * d.zero_moving)).collect();
        let least = self
            .tasks
            .iter()
            .min_by_key(|t| t.annotated)
            .map_or(String::new(), |t| format!("{} ({})", t.task, t.annotated));
        format!(
            "exact-zero actions on moving frames (%): {}; lag-1 autocorrelation x {:.2}; least annotated task: {least}",
            z.join(", "),
            self.dims[0].autocorr
        )
    }

    pub fn markdown(&self, name: &str) -> String {
        let mut s = format!(
            "# Dataset statistics: {name}\n\n{} frames, {} with the arm moving (TCP > {} mm or > {} rad to the next \
             frame).\n\n## Action labels (`rel_actions`)\n\n| dim | exact 0, all frames | exact 0, moving frames | \
             mean abs | lag-1 autocorrelation |\n|---|---|---|---|---|\n",
            self.frames,
            self.moving_frames,
            MOVING_POS * 1e3,
            MOVING_ORN
        );
        for d in &self.dims {
            s += &format!(
                "| {} | {:.1} % | {:.1} % | {:.3} | {:.2} |\n",
                d.dim,
                100.0 * d.zero_all,
                100.0 * d.zero_moving,
                d.mean_abs,
                d.autocorr
            );
        }
        s += &format!(
            "\n## Tasks\n\nAnnotations (the oracle's verdicts over skill windows), the teleoperator's attempts, those \
             confirmed, and the confirmed windows' lengths. Other windows: {} put-downs, {} idle motions.\n\n\
             | task | annotated | attempts | confirmed | mean length | median length |\n|---|---|---|---|---|---|\n",
            self.put_downs, self.idle
        );
        for t in &self.tasks {
            s += &format!(
                "| {} | {} | {} | {} | {:.0} | {:.0} |\n",
                t.task, t.annotated, t.attempts, t.confirmed, t.mean_len, t.median_len
            );
        }
        s
    }
}

/// Writes `stats.md`, `stats.json` and one histogram PNG per action dimension into `dir`.
pub fn write(stats: &DataStats, name: &str, dir: &std::path::Path) -> anyhow::Result<()> {
    use crate::viz::plot::{Chart, Series, save_chart};
    std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("creating {}: {e}", dir.display()))?;
    crate::util::atomic_write(&dir.join("stats.md"), stats.markdown(name).as_bytes())?;
    crate::util::atomic_write(&dir.join("stats.json"), serde_json::to_string_pretty(stats)?.as_bytes())?;
    for d in &stats.dims {
        let w = 2.0 / BINS as f64;
        let points: Vec<[f64; 2]> = d
            .histogram
            .iter()
            .enumerate()
            .flat_map(|(i, &h)| [[-1.0 + i as f64 * w, 100.0 * h], [-1.0 + (i + 1) as f64 * w, 100.0 * h]])
            .collect();
        let series = [Series { name: d.dim.clone(), points }];
        save_chart(
            &dir.join(format!("hist_{}.png", d.dim)),
            &format!("{name}: action label {} ({:.1} % exact 0 on moving frames)", d.dim, 100.0 * d.zero_moving),
            "action value",
            "% of frames",
            Chart::Lines(&series),
            [720, 400],
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_of_a_hand_made_episode() {
        // Four frames: the arm moves on the first two (x label 0.5 then 0), stands on the last two.
        let rel = [[0.5, 0.0, 0.0, 0.0, 0.0, 0.1, 1.0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 1.0], [0.0; 7], [0.0; 7]];
        let mut obs = [[0.0; 15]; 4];
        obs[1][0] = 0.01;
        obs[2][0] = 0.02;
        obs[3][0] = 0.02;
        let next = [
            [0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            [0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            [0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            [0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        ];
        let win = [
            Window { start: 0, end: 3, kind: WindowKind::Task, task: Some(14), done: 1 << 14 },
            Window { start: 3, end: 4, kind: WindowKind::Idle, task: None, done: 0 },
        ];
        let ann = [(0, 3, 1u64 << 14)];
        let ep = EpisodeView { rel_actions: &rel, robot_obs: &obs, next_pose: &next, annotations: &ann, windows: &win };
        let s = compute(&[ep]);
        assert_eq!((s.frames, s.moving_frames), (4, 2));
        let x = &s.dims[0];
        assert!((x.zero_all - 0.75).abs() < 1e-12 && (x.zero_moving - 0.5).abs() < 1e-12, "{x:?}");
        assert!((x.mean_abs - 0.125).abs() < 1e-12);
        assert!((s.dims[1].zero_all - 1.0).abs() < 1e-12 && s.dims[1].autocorr == 0.0, "a constant dim");
        assert!((s.dims[5].zero_moving - 0.0).abs() < 1e-12, "yaw moves on both moving frames");
        // x: pairs (0.5, 0), (0, 0), (0, 0): mean x 1/6, mean y 0 -> cov 0 - 0 = 0.
        assert!(x.autocorr.abs() < 1e-12, "{}", x.autocorr);
        assert!((x.histogram.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert_eq!(x.histogram[30], 0.25, "0.5 falls in bin 30 of 40");
        let open = &s.tasks[14];
        assert_eq!((open.annotated, open.attempts, open.confirmed), (1, 1, 1));
        assert_eq!((open.mean_len, open.median_len), (3.0, 3.0));
        assert_eq!((s.idle, s.put_downs), (1, 0));
        assert!(s.markdown("hand").contains("| open_drawer | 1 | 1 | 1 | 3 | 3 |"));
    }
}
