//! The evaluation pair indexes of the validation episodes: pairs of (start, end) frames whose
//! oracle verdict is exactly n ∈ {1, 2, 3} tasks, for two protocols.
//!
//! (Design notes: docs/design.md, "Module notes", `data/index.rs`.)

use super::store::{Pair, Window};
use crate::sim::tasks::{SceneInfo, TaskSet, completed_tasks};

/// Minimal pair length (exclusive), as in the reference.
pub const MIN_PAIR_LEN: usize = 10;

/// Reference-protocol pairs of one episode, given the scene info of each of its frames; `offset`
/// is the global id of its first frame.
pub fn episode_pairs(infos: &[SceneInfo], offset: usize, max_len: [usize; 3]) -> Vec<Pair> {
    let longest = max_len.iter().copied().max().unwrap_or(0);
    let mut out = Vec::new();
    let mut seen: Vec<u64> = Vec::with_capacity(16);
    for i in 0..infos.len() {
        let hi = (i + longest).min(infos.len());
        seen.clear();
        for j in (i + MIN_PAIR_LEN + 1)..hi {
            let t = completed_tasks(&infos[i], &infos[j]);
            let n = t.len() as usize;
            if (1..=3).contains(&n) && j - i < max_len[n - 1] && !seen.contains(&t.0) {
                seen.push(t.0);
                out.push(Pair { start: offset + i, end: offset + j, n_tasks: n as u32, tasks: t.0 });
            }
        }
    }
    out
}

/// Window-protocol pairs of one episode: `windows` in local frames, in order; `is_test[w]` says
/// whether window `w` may start a pair (see the module notes); `offset` as for [`episode_pairs`].
/// Sorted by (start, n).
pub fn window_pairs(
    infos: &[SceneInfo],
    windows: &[Window],
    is_test: &[bool],
    offset: usize,
    max_len: [usize; 3],
) -> Vec<Pair> {
    let tasks: Vec<(usize, &Window)> = windows.iter().enumerate().filter(|(_, w)| w.confirmed()).collect();
    let mut out = Vec::new();
    for (k, &(w, first)) in tasks.iter().enumerate() {
        if !is_test.get(w).copied().unwrap_or(false) {
            continue;
        }
        let s = first.start;
        for n in 1..=3usize {
            let Some(chain) = tasks.get(k..k + n) else { break };
            let target = TaskSet::from_ids(&chain.iter().filter_map(|(_, c)| c.task).collect::<Vec<_>>());
            if target.len() as usize != n {
                continue; // the same task twice is not an n-task chain
            }
            let last = chain[n - 1].1.end.min(infos.len() - 1);
            let hi = last.min(s + max_len[n - 1] - 1);
            if let Some(j) = (s + MIN_PAIR_LEN + 1..=hi).find(|&j| completed_tasks(&infos[s], &infos[j]) == target) {
                out.push(Pair { start: offset + s, end: offset + j, n_tasks: n as u32, tasks: target.0 });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::store::WindowKind;
    use crate::sim::tasks::{BlockInfo, PartSet, task_id};
    use crate::sim::{Part, TableLink};

    fn still() -> SceneInfo {
        let block = |x: f64| BlockInfo {
            pos: [x, -0.1, 0.46],
            rot: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            lin_vel: [0.0; 3],
            ang_vel: [0.0; 3],
            contacts: PartSet::of(&[Part::Table(TableLink::Base)]),
        };
        SceneInfo {
            blocks: [block(0.0), block(0.1), block(0.2)],
            robot_contacts: PartSet::EMPTY,
            slide: 0.0,
            drawer: 0.0,
            led: false,
            bulb: false,
        }
    }

    fn window(start: usize, end: usize, task: Option<&str>, kind: WindowKind, infos: &[SceneInfo]) -> Window {
        let done = completed_tasks(&infos[start], &infos[end.min(infos.len() - 1)]).0;
        Window { start, end, kind, task: task.map(|t| task_id(t).unwrap()), done }
    }

    #[test]
    fn window_pairs_follow_the_task_windows_skip_idle_and_keep_exact_verdicts() {
        // 70 frames: the drawer opens over frames 5..15, the LED goes on at 30, the door slides
        // left over 38..48, the LED goes off again at 56; a failed attempt at the switch 60..70.
        let infos: Vec<SceneInfo> = (0..70usize)
            .map(|f| {
                let mut s = still();
                s.drawer = (f.saturating_sub(5) as f64 * 0.02).min(0.2);
                s.led = (30..56).contains(&f);
                s.slide = (f.saturating_sub(38) as f64 * 0.02).min(0.2);
                s
            })
            .collect();
        let w = [
            window(0, 15, Some("open_drawer"), WindowKind::Task, &infos),
            window(15, 20, None, WindowKind::Idle, &infos),
            window(20, 35, Some("turn_on_led"), WindowKind::Task, &infos),
            window(35, 50, Some("move_slider_left"), WindowKind::Task, &infos),
            window(50, 60, Some("turn_off_led"), WindowKind::Task, &infos),
            window(60, 69, Some("turn_on_lightbulb"), WindowKind::Task, &infos),
        ];
        assert!(w[0].confirmed() && !w[1].confirmed() && !w[5].confirmed(), "the switch attempt failed");
        let ids = |names: &[&str]| TaskSet::from_ids(&names.iter().map(|n| task_id(n).unwrap()).collect::<Vec<_>>()).0;
        let pair = |start: usize, end: usize, n: u32, names: &[&str]| Pair {
            start: 100 + start,
            end: 100 + end,
            n_tasks: n,
            tasks: ids(names),
        };
        // Window 3 ("move_slider_left") starts no pair (say its hand starts at the handle), but it
        // still counts in the chains of the earlier windows.
        let tests = [true, true, true, false, true, true];
        let got = window_pairs(&infos, &w, &tests, 100, [300, 300, 450]);
        let want = vec![
            // From the drawer window: 1 task ends when the drawer passed 0.12 (frame 12 > 10 frames).
            pair(0, 12, 1, &["open_drawer"]),
            // 2 tasks: the idle window is skipped, the LED window follows.
            pair(0, 30, 2, &["open_drawer", "turn_on_led"]),
            // 3 tasks: the door passes 0.15 at frame 46.
            pair(0, 46, 3, &["open_drawer", "turn_on_led", "move_slider_left"]),
            pair(20, 31, 1, &["turn_on_led"]),
            pair(20, 46, 2, &["turn_on_led", "move_slider_left"]),
            // No 3-task pair from the LED window: turning the LED off undoes turning it on, so no
            // frame shows exactly those three tasks.
            // The LED-off window is too short for a pair (56 − 50 ≤ 10), and nothing follows it
            // but the failed switch attempt.
        ];
        assert_eq!(got, want);
        // Nothing is a test: no pairs at all.
        assert!(window_pairs(&infos, &w, &[false; 6], 0, [300, 300, 450]).is_empty());
        // Length limits apply per number of tasks.
        let short = window_pairs(&infos, &w, &tests, 0, [300, 28, 450]);
        let twos: Vec<(usize, usize)> = short.iter().filter(|p| p.n_tasks == 2).map(|p| (p.start, p.end)).collect();
        assert_eq!(twos, vec![(20, 46)], "the 30-frame chain from frame 0 is too long");
    }
}
