//! The evaluation pair index: from validation episodes, the (start, end) frame pairs whose oracle
//! verdict is exactly n ∈ {1, 2, 3} tasks.
//!
//! For each start frame and each distinct verdict we keep the *earliest* end frame with that
//! verdict: later ends with the same task set show the same goal situation after extra motion, and
//! every pair protocol in use (the reference's and TACO-RL's) takes the shortest pairs first. Keeping
//! all of them would store millions of near-duplicate pairs per hour of play.
//!
//! Length limits: end − start > 10 (the reference's `prepare_tasks`) and end − start < max_len[n−1]
//! (default 300 / 450 / 600 frames: TACO-RL's easy 1-task filter < 300, and proportionally longer
//! for 2 and 3 tasks so that a pair fits its 300 / 300 / 450-step rollout horizon at about the play
//! speed). The scene info of every frame is recomputed by restoring its `sim_state`, which gives
//! exactly the contacts seen during collection.

use super::store::Pair;
use crate::sim::tasks::{SceneInfo, completed_tasks};

/// Minimal pair length (exclusive), as in the reference.
pub const MIN_PAIR_LEN: usize = 10;

/// Pairs of one episode, given the scene info of each of its frames; `offset` is the global id of
/// its first frame.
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
