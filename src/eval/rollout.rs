//! The rollout runner: evaluation pairs run in lockstep batches. Each step the agent gets the
//! observations of every active rollout at once (one batched network call), then the environment
//! steps are spread over the `EnvPool` workers. A rollout's simulator state travels with its jobs
//! (`SimState` restores exactly), so any worker can step any rollout.
//!
//! (Design notes: docs/design.md, "Module notes", `eval/rollout.rs`.)

use crate::agent::milestones::Switch;
use crate::agent::{Agent, Episode, Observation};
use crate::config::Config;
use crate::data::features::state_features;
use crate::data::resize::Resizer;
use crate::data::store::{Dataset, Pair};
use crate::nn::device::with_cpu_threads;
use crate::sim::noise::RandomActions;
use crate::sim::pool::{EnvFactory, EnvPool, JobError};
use crate::sim::state::SimState;
use crate::sim::tasks::{SceneInfo, TaskSet, completed_tasks_in};
use crate::sim::{Camera, Env, Scene, SimError};
use anyhow::{Context, Result};
use serde::Serialize;
use std::cell::RefCell;
use std::sync::Arc;
use std::time::Instant;

/// One rollout to run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RolloutSpec {
    pub pair: Pair,
    pub horizon: usize,
    /// Keep every observed frame (milestone dumps and GIFs).
    pub keep_frames: bool,
}

/// The outcome of one rollout (one line of the report's per-rollout records).
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct RolloutRecord {
    pub start: usize,
    pub end: usize,
    pub n_tasks: u32,
    /// Target task names.
    pub tasks: Vec<String>,
    pub success: bool,
    /// Steps taken (to success, or the horizon).
    pub steps: usize,
    pub horizon: usize,
    /// Target tasks holding at the last step.
    pub completed: Vec<String>,
    pub plans: usize,
    /// Planning time of this rollout (seconds; batched plans are shared evenly).
    pub plan_s: f64,
    /// Agent time per step (ms; batched calls shared evenly).
    pub act_ms: f64,
    /// Simulator time per step (ms of worker time: reset, physics, rendering, oracle).
    pub sim_ms: f64,
    pub switches: Vec<Switch>,
    /// Set when the simulator failed during the rollout (counted as a failure).
    pub error: Option<String>,
    #[serde(skip)]
    pub plan: Vec<Vec<f32>>,
    /// The initial plan's sampled planning-space rows ([`crate::agent::AgentTrace::planned`]).
    #[serde(skip)]
    pub planned: Vec<Vec<f32>>,
    /// Every frame the agent saw (start first), when kept.
    #[serde(skip)]
    pub frames: Vec<Vec<u8>>,
    #[serde(skip)]
    pub goal_image: Vec<u8>,
}

/// Thread-local render buffers of a pool worker (no per-step allocation).
struct Scratch {
    render: Vec<u8>,
    resizer: Option<Resizer>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = const { RefCell::new(Scratch { render: Vec::new(), resizer: None }) };
}

/// Fills `obs` from the environment: the state always, the static image (rendered at the render
/// size, area-resized to `size`) when `size > 0`.
fn observe(env: &mut Env, size: u32, render_size: u32, obs: &mut Observation) -> Result<(), SimError> {
    obs.state = state_features(&env.robot_obs(), &env.scene_obs());
    if size == 0 {
        obs.image.clear();
        return Ok(());
    }
    SCRATCH.with(|c| {
        let mut c = c.borrow_mut();
        let n = (render_size * render_size * 3) as usize;
        c.render.resize(n, 0);
        let Scratch { render, resizer } = &mut *c;
        env.render(Camera::Static, render)?;
        let rs = resizer.get_or_insert_with(|| Resizer::new(render_size, size));
        obs.image.resize((size * size * 3) as usize, 0);
        rs.resize(render, &mut obs.image);
        Ok(())
    })
}

struct Active {
    slot: usize,
    spec: RolloutSpec,
    state: Option<SimState>,
    obs: Observation,
    start_info: Arc<SceneInfo>,
    target: TaskSet,
    steps: usize,
    completed: TaskSet,
    success: bool,
    act_s: f64,
    sim_s: f64,
    frames: Vec<Vec<u8>>,
    goal_image: Vec<u8>,
    error: Option<String>,
    /// The robustness experiment's random actions (`sim.random_action_prob`).
    noise: RandomActions,
}

struct Begun {
    start: Observation,
    goal: Observation,
    info: SceneInfo,
    state: SimState,
    sim_s: f64,
}

struct Stepped {
    state: SimState,
    obs: Observation,
    completed: TaskSet,
    sim_s: f64,
}

/// Runs every spec with `agent` (its network calls on `eval.torch_threads` libtorch threads);
/// records come back in spec order.
pub fn run_rollouts(
    cfg: &Config,
    ds: &Dataset,
    specs: &[RolloutSpec],
    agent: &mut dyn Agent,
    show_progress: bool,
) -> Result<Vec<RolloutRecord>> {
    let todo: Vec<usize> = (0..specs.len()).collect();
    let done = run_some_rollouts(cfg, ds, specs, &todo, agent, show_progress, &mut |_, _| Ok(()))?;
    Ok(done.into_iter().map(|(_, r)| r).collect())
}

/// Runs the specs `todo` (indices into `specs`, which stay the rollouts' `Episode::id`), calling
/// `on_done(index, record)` as each one finishes (an evaluation appends it to its journal there);
/// the records come back in `todo` order.
pub fn run_some_rollouts(
    cfg: &Config,
    ds: &Dataset,
    specs: &[RolloutSpec],
    todo: &[usize],
    agent: &mut dyn Agent,
    show_progress: bool,
    on_done: &mut dyn FnMut(usize, &RolloutRecord) -> Result<()>,
) -> Result<Vec<(usize, RolloutRecord)>> {
    let batch = Batch { cfg, ds, specs, todo, show_progress };
    with_cpu_threads(cfg.eval.torch_threads, || rollouts(batch, agent, on_done))
}

/// What [`rollouts`] runs (the arguments of [`run_some_rollouts`]).
struct Batch<'a> {
    cfg: &'a Config,
    ds: &'a Dataset,
    specs: &'a [RolloutSpec],
    todo: &'a [usize],
    show_progress: bool,
}

fn rollouts(
    batch: Batch<'_>,
    agent: &mut dyn Agent,
    on_done: &mut dyn FnMut(usize, &RolloutRecord) -> Result<()>,
) -> Result<Vec<(usize, RolloutRecord)>> {
    let Batch { cfg, ds, specs, todo, show_progress } = batch;
    let e = &cfg.eval;
    // Rendering costs most of a state agent's rollout: only rollouts whose agent looks at images,
    // or whose frames are kept for a GIF, render (`size` 0 = no image).
    let agent_images = agent.needs_images();
    let images = agent_images || todo.iter().any(|&i| specs[i].keep_frames);
    let size_of = |spec: &RolloutSpec| if agent_images || spec.keep_frames { ds.meta.static_size } else { 0 };
    let render_size = cfg.render.static_size;
    let scene = Scene::load(cfg.render.static_size.max(cfg.render.gripper_size))?;
    let factory: EnvFactory = {
        let cfg = cfg.clone();
        Arc::new(move |_| {
            if images {
                Env::with_renderer(Arc::clone(&scene), &cfg.sim, &cfg.render)
            } else {
                Ok(Env::new(Arc::clone(&scene), &cfg.sim))
            }
        })
    };
    // No more simulators than rollouts to run.
    let pool = EnvPool::new(e.workers.min(todo.len()).max(1), factory);
    let physics_len = ds.meta.sim_state_len;
    let state_of = |frame: usize| -> Result<SimState> {
        let low = ds.low(frame)?;
        let n = SimState::physics_len_of(physics_len);
        SimState::from_flat(&low.sim_state, n)
            .with_context(|| format!("{}: sim_state of frame {frame}", ds.dir.display()))
    };

    let bar = crate::util::progress_bar(todo.len() as u64, show_progress, "rollouts");
    let mut records: Vec<Option<RolloutRecord>> = vec![None; specs.len()];
    let mut next = 0usize;
    let mut active: Vec<(usize, Active)> = Vec::new();
    let mut free: Vec<usize> = (0..e.batch.max(1)).rev().collect();
    let (mut successes, mut done) = (0usize, 0usize);
    loop {
        // Start new rollouts in the free slots.
        let mut starting = Vec::new();
        while next < todo.len() && !free.is_empty() {
            let spec = specs[todo[next]];
            starting.push((
                todo[next],
                free.pop().expect("free slot"),
                state_of(spec.pair.start)?,
                state_of(spec.pair.end)?,
            ));
            next += 1;
        }
        if !starting.is_empty() {
            let jobs: Vec<(SimState, SimState, u32)> =
                starting.iter().map(|(i, _, s, g)| (s.clone(), g.clone(), size_of(&specs[*i]))).collect();
            let begun = pool.map(jobs, move |env, (start, goal, size)| {
                let t0 = Instant::now();
                let mut g = Observation::empty();
                env.reset_to(&goal)?;
                observe(env, size, render_size, &mut g)?;
                let mut s = Observation::empty();
                env.reset_to(&start)?;
                observe(env, size, render_size, &mut s)?;
                Ok(Begun { start: s, goal: g, info: env.info(), state: start, sim_s: t0.elapsed().as_secs_f64() })
            });
            for ((idx, slot, _, _), b) in starting.into_iter().zip(begun) {
                let spec = specs[idx];
                let b = b.map_err(job_error).with_context(|| format!("resetting to pair {:?}", spec.pair))?;
                let episode = Episode { id: idx, start: spec.pair.start, end: spec.pair.end };
                agent.begin(slot, episode, &b.start, &b.goal)?;
                let frames = if spec.keep_frames { vec![b.start.image.clone()] } else { vec![] };
                active.push((
                    idx,
                    Active {
                        slot,
                        spec,
                        state: Some(b.state),
                        obs: b.start,
                        start_info: Arc::new(b.info),
                        target: TaskSet(spec.pair.tasks),
                        steps: 0,
                        completed: TaskSet::default(),
                        success: false,
                        act_s: 0.0,
                        sim_s: b.sim_s,
                        frames,
                        goal_image: b.goal.image,
                        error: None,
                        noise: RandomActions::new(
                            cfg.sim.random_action_prob,
                            (spec.pair.start as u64) << 32 | spec.pair.end as u64,
                        ),
                    },
                ));
            }
        }
        if active.is_empty() {
            break;
        }

        // One batched agent call.
        let t0 = Instant::now();
        let slots: Vec<usize> = active.iter().map(|(_, a)| a.slot).collect();
        let actions = {
            let obs: Vec<&Observation> = active.iter().map(|(_, a)| &a.obs).collect();
            agent.act(&slots, &obs)?
        };
        let share = t0.elapsed().as_secs_f64() / active.len() as f64;

        // The environment steps, spread over the pool.
        let jobs: Vec<_> = active
            .iter_mut()
            .zip(&actions)
            .map(|((_, a), act)| {
                a.act_s += share;
                let obs = std::mem::replace(&mut a.obs, Observation::empty());
                let act = a.noise.apply(act);
                (a.state.take().expect("state"), act, Arc::clone(&a.start_info), a.target, obs, size_of(&a.spec))
            })
            .collect();
        let stepped = pool.map(jobs, move |env, (state, action, start_info, target, mut obs, size)| {
            let t = Instant::now();
            env.reset_to(&state)?;
            env.step(&action)?;
            let completed = completed_tasks_in(&start_info, &env.info(), target);
            observe(env, size, render_size, &mut obs)?;
            Ok(Stepped { state: env.state(), obs, completed, sim_s: t.elapsed().as_secs_f64() })
        });
        let mut still = Vec::with_capacity(active.len());
        for ((idx, mut a), r) in active.into_iter().zip(stepped) {
            a.steps += 1;
            match r {
                Ok(s) => {
                    a.sim_s += s.sim_s;
                    a.completed = s.completed;
                    a.success = s.completed == a.target;
                    if a.spec.keep_frames {
                        a.frames.push(s.obs.image.clone());
                    }
                    a.state = Some(s.state);
                    a.obs = s.obs;
                }
                Err(err) => {
                    let msg = job_error(err).to_string();
                    eprintln!("warning: rollout of pair {:?} stopped by the simulator: {msg}", a.spec.pair);
                    a.error = Some(msg);
                }
            }
            if a.success || a.error.is_some() || a.steps >= a.spec.horizon {
                let trace = agent.finish(a.slot);
                free.push(a.slot);
                done += 1;
                successes += a.success as usize;
                bar.inc(1);
                bar.set_message(format!("success {:.0}%", 100.0 * successes as f64 / done as f64));
                let names = |t: TaskSet| t.names().into_iter().map(String::from).collect::<Vec<_>>();
                let record = RolloutRecord {
                    start: a.spec.pair.start,
                    end: a.spec.pair.end,
                    n_tasks: a.spec.pair.n_tasks,
                    tasks: names(a.target),
                    success: a.success,
                    steps: a.steps,
                    horizon: a.spec.horizon,
                    completed: names(a.completed),
                    plans: trace.plans,
                    plan_s: trace.plan_s,
                    act_ms: 1e3 * a.act_s / a.steps as f64,
                    sim_ms: 1e3 * a.sim_s / (a.steps + 1) as f64,
                    switches: trace.switches,
                    error: a.error,
                    plan: trace.plan,
                    planned: trace.planned,
                    frames: a.frames,
                    goal_image: a.goal_image,
                };
                on_done(idx, &record)?;
                records[idx] = Some(record);
            } else {
                still.push((idx, a));
            }
        }
        active = still;
    }
    bar.finish_and_clear();
    Ok(todo.iter().map(|&i| (i, records[i].take().expect("every rollout finished"))).collect())
}

fn job_error(e: JobError) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}
