//! Measures each scripted skill's success with the task oracle: for every task, random starting
//! states where the skill is feasible (prerequisites set up by reset or by running another skill),
//! one attempt each, success iff the oracle finds the task between the skill's first and last frame.

use super::skills::{Ctx, Plan, plan};
use super::symbolic::Loc;
use super::teleop::{Direct, Style, Teleop};
use crate::config::Config;
use crate::sim::env::{Articulation, BlockPose, sample_block_poses};
use crate::sim::tasks::{Predicate, TASKS, TaskSet, completed_tasks_in, task_id};
use crate::sim::{Block, Env, Scene, TableLink};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::sync::Arc;

/// Success statistics of one skill.
#[derive(Debug, Clone, PartialEq)]
pub struct SkillStat {
    pub task: &'static str,
    pub attempts: usize,
    pub successes: usize,
    pub mean_steps: f64,
}

impl SkillStat {
    pub fn rate(&self) -> f64 {
        self.successes as f64 / self.attempts.max(1) as f64
    }
}

/// Sets up a random state in which `task`'s skill can be attempted, and plans it.
pub fn setup(env: &mut Env, task: usize, rng: &mut ChaCha8Rng, style: Style, scale: (f64, f64)) -> Option<Plan> {
    let mut poses = sample_block_poses(env.scene(), rng.random());
    let mut art = Articulation {
        slide: if rng.random_bool(0.5) { 0.0 } else { 0.28 },
        drawer: if rng.random_bool(0.5) { 0.0 } else { 0.22 },
        led: rng.random_bool(0.5),
        bulb: rng.random_bool(0.5),
    };
    let needs_held = matches!(TASKS[task].predicate, Predicate::Place(_) | Predicate::Stack);
    match TASKS[task].predicate {
        Predicate::Lift(b, _, TableLink::Drawer) => {
            art.drawer = 0.22;
            poses[b.index()] = BlockPose {
                pos: [rng.random_range(0.08..0.28), rng.random_range(-0.34..-0.27), 0.331],
                yaw: rng.random_range(-3.1..3.1),
            };
        }
        Predicate::Unstack => {
            let top = rng.random_range(0..3);
            let bottom = (top + rng.random_range(1..3)) % 3;
            let base = BlockPose {
                pos: [rng.random_range(0.05..0.3), rng.random_range(-0.13..-0.06), 0.46],
                yaw: poses[bottom].yaw,
            };
            // Move the third block out of the way (onto the shelf's sampled pose or far right).
            let other = 3 - top - bottom;
            if poses[other].pos[1] < 0.0 {
                poses[other] = BlockPose { pos: [-0.25, 0.075, 0.46], yaw: 0.0 };
            }
            poses[bottom] = base;
            poses[top] =
                BlockPose { pos: [base.pos[0], base.pos[1], 0.5005], yaw: base.yaw + rng.random_range(-0.2..0.2) };
        }
        Predicate::Lift(b, _, TableLink::Plank) => {
            // On the open half of the shelf, the other two blocks on the table.
            let q = art.slide;
            let (lo, hi) = if q < 0.1 { (-0.36, -0.16) } else { (-0.03, 0.11) };
            poses[b.index()] = BlockPose {
                pos: [rng.random_range(lo..hi), rng.random_range(0.05..0.085), 0.46],
                yaw: rng.random_range(-3.1..3.1),
            };
            let spots = [[0.06, -0.11], [0.26, -0.11]];
            for (k, o) in Block::ALL.iter().filter(|&&o| o != b).enumerate() {
                poses[o.index()] =
                    BlockPose { pos: [spots[k][0], spots[k][1], 0.46], yaw: rng.random_range(-3.1..3.1) };
            }
        }
        Predicate::PushIntoDrawer | Predicate::Place(TableLink::Drawer) => art.drawer = 0.22,
        _ => {}
    }
    env.reset_with(&poses, &art);
    if needs_held {
        // Pick up a table block first.
        let ctx = Ctx::new(env);
        let lift = Block::ALL.iter().find_map(|b| {
            let id = task_id(&format!("lift_{}_block_table", b.name())).ok()?;
            plan(id, &ctx, rng)
        })?;
        let mut t = Teleop::new(Direct(env), rng, style, scale);
        t.execute(&lift).ok()?;
        Ctx::new(env).sym.held()?;
    }
    let ctx = Ctx::new(env);
    if ctx.sym.blocks.contains(&Loc::Lost) {
        return None;
    }
    plan(task, &ctx, rng)
}

/// Runs `attempts` attempts of `task`'s skill from random feasible states, in `style` (or a
/// play style drawn per attempt).
pub fn measure_task(
    cfg: &Config,
    scene: &Arc<Scene>,
    task: usize,
    attempts: usize,
    seed: u64,
    style: Option<Style>,
) -> SkillStat {
    let mut env = Env::new(Arc::clone(scene), &cfg.sim);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (task as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let scale = (cfg.sim.max_rel_pos, cfg.sim.max_rel_orn);
    let (mut successes, mut done, mut steps) = (0, 0, 0usize);
    let mut tries = 0;
    while done < attempts && tries < attempts * 40 {
        tries += 1;
        // `None`: a fresh play style per attempt, as during collection.
        let style = style.unwrap_or_else(|| Style::sample(&mut rng));
        let Some(p) = setup(&mut env, task, &mut rng, style, scale) else { continue };
        let start = env.info();
        let mut t = Teleop::new(Direct(&mut env), &mut rng, style, scale);
        let ok = t.execute(&p);
        steps += t.steps;
        done += 1;
        if ok.is_ok() && completed_tasks_in(&start, &env.info(), TaskSet::from_ids(&[task])).contains(task) {
            successes += 1;
        }
    }
    SkillStat { task: TASKS[task].name, attempts: done, successes, mean_steps: steps as f64 / done.max(1) as f64 }
}

/// Measures every task's skill in parallel (one environment per task).
/// With `only`, just the tasks whose name contains it.
pub fn measure_all(
    cfg: &Config,
    attempts: usize,
    seed: u64,
    style: Option<Style>,
    only: Option<&str>,
) -> anyhow::Result<Vec<SkillStat>> {
    let scene = Scene::load(cfg.render.static_size.max(cfg.render.gripper_size))?;
    let tasks: Vec<usize> = (0..TASKS.len()).filter(|&t| only.is_none_or(|o| TASKS[t].name.contains(o))).collect();
    Ok(tasks.into_par_iter().map(|t| measure_task(cfg, &scene, t, attempts, seed, style)).collect())
}
