//! Which skill windows may start an evaluation pair (`data::index::window_pairs`): a window tests
//! its task only if the work is still to do when it starts. Two rules, both about the start frame:
//!
//! 1. **Distance**: the TCP is at least `collect.pair_min_dist` from where the task acts — the
//!    handle, button or switch it moves, the block it moves, or for placements and stacking the spot
//!    where the block comes to rest. A skill that ends at the object of the next (pressing the button
//!    twice, pushing the door back) leaves such starts.
//! 2. **No motion**: holding the arm still for `PROBE_STEPS` steps, with the gripper open and with
//!    it closed, does not complete the task (a block held above the open drawer is "placed" by
//!    opening the hand).

use crate::data::store::Window;
use crate::sim::math::{self, Vec3};
use crate::sim::tasks::{Predicate, SceneInfo, TASKS, TaskSet, completed_tasks_in};
use crate::sim::{Block, Env, SimError, SimState};

/// Steps of each no-motion probe.
pub const PROBE_STEPS: usize = 30;

/// Where `task` acts, seen from the states at the start (`env` restored there, `start` its info)
/// and the end (`end`) of its window.
pub fn task_site(env: &Env, task: usize, start: &SceneInfo, end: &SceneInfo) -> Vec3 {
    let ids = &env.scene().ids;
    let moved = || {
        Block::ALL
            .into_iter()
            .max_by(|&a, &b| {
                let d = |x: Block| math::norm(math::sub(end.block(x).pos, start.block(x).pos));
                d(a).total_cmp(&d(b))
            })
            .unwrap_or(Block::Red)
    };
    match TASKS[task].predicate {
        Predicate::MoveDoor(crate::sim::tasks::Door::Drawer, _) => env.geom_pos(ids.drawer_handle_geom),
        Predicate::MoveDoor(crate::sim::tasks::Door::Slide, _) => env.geom_pos(ids.slide_handle_geom),
        Predicate::Toggle(crate::sim::tasks::Light::Led, ..) => env.geom_pos(ids.button_geom),
        Predicate::Toggle(crate::sim::tasks::Light::Bulb, ..) => env.geom_pos(ids.switch_geom),
        Predicate::Rotate(b, _) | Predicate::Push(b, _) | Predicate::Lift(b, ..) => start.block(b).pos,
        Predicate::Unstack | Predicate::PushIntoDrawer => start.block(moved()).pos,
        Predicate::Place(_) | Predicate::Stack => end.block(moved()).pos,
    }
}

/// Whether window `w` of an episode is a test of its task (module notes); `state_of(f)` restores
/// local frame f's recorded state, `infos` are the episode's per-frame scene infos.
pub fn is_test(
    env: &mut Env,
    w: &Window,
    infos: &[SceneInfo],
    state: &SimState,
    min_dist: f64,
) -> Result<bool, SimError> {
    let Some(task) = w.task.filter(|_| w.confirmed()) else { return Ok(false) };
    let end = &infos[w.end.min(infos.len() - 1)];
    let start = &infos[w.start];
    env.reset_to(state)?;
    let (tcp, _) = env.tcp_pose_rot();
    if math::norm(math::sub(tcp, task_site(env, task, start, end))) < min_dist {
        return Ok(false);
    }
    let target = TaskSet::from_ids(&[task]);
    for gripper in [1.0, -1.0] {
        env.reset_to(state)?;
        for _ in 0..PROBE_STEPS {
            env.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, gripper])?;
            if completed_tasks_in(start, &env.info(), target) == target {
                return Ok(false);
            }
        }
    }
    Ok(true)
}
