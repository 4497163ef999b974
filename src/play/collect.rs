//! Play-data collection: long continuous episodes of scripted teleoperation (random feasible
//! tasks one after another, no resets in between, play-like variation, failed attempts left in),
//! recorded frame by frame and written to the HDF5 store by an `EnvPool`.

use super::skills::{Actuator, Ctx, Plan, Style, Teleop, plan, plan_put_down};
use super::symbolic::Loc;
use crate::config::{CollectConfig, Config};
use crate::data::index::episode_pairs;
use crate::data::resize::Resizer;
use crate::data::store::{
    EpisodeData, EpisodeEntry, Meta, StoreError, complete_episodes, read_episode, write_episode, write_meta,
};
use crate::sim::env::{Articulation, Images, sample_block_poses};
use crate::sim::noise::RandomActions;
use crate::sim::pool::{EnvFactory, EnvPool};
use crate::sim::tasks::{SceneInfo, TASKS, completed_tasks};
use crate::sim::{Env, Scene, SimError, SimState};
use anyhow::{Context, Result, bail};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Live counters shared with the progress bar.
#[derive(Debug, Default)]
pub struct Progress {
    pub frames: AtomicUsize,
    pub tasks: AtomicUsize,
}

/// Records every step: observations and images before the action, the action, the next pose.
struct Recorder<'a> {
    env: &'a mut Env,
    ep: &'a mut EpisodeData,
    render: Images,
    resize_static: Resizer,
    resize_gripper: Resizer,
    state: Vec<f64>,
    limit: usize,
    progress: &'a Progress,
    /// The robustness experiment's random actions (`sim.random_action_prob`).
    noise: RandomActions,
}

impl Recorder<'_> {
    fn full(&self) -> bool {
        self.ep.len() >= self.limit
    }
}

/// Raised through `SimError` when the episode has all its frames.
const FULL: &str = "episode full";

impl Actuator for Recorder<'_> {
    fn env(&self) -> &Env {
        self.env
    }

    fn act(&mut self, action: &[f64; 7]) -> Result<(), SimError> {
        if self.full() {
            return Err(SimError::BadAction { action: action.to_vec(), reason: FULL.into() });
        }
        self.env.render_images(&mut self.render)?;
        let (ns, ng) = (self.ep.static_size as usize, self.ep.gripper_size as usize);
        let (os, og) = (self.ep.rgb_static.len(), self.ep.rgb_gripper.len());
        self.ep.rgb_static.resize(os + ns * ns * 3, 0);
        self.ep.rgb_gripper.resize(og + ng * ng * 3, 0);
        self.resize_static.resize(&self.render.rgb_static, &mut self.ep.rgb_static[os..]);
        self.resize_gripper.resize(&self.render.rgb_gripper, &mut self.ep.rgb_gripper[og..]);
        self.ep.robot_obs.push(self.env.robot_obs());
        self.ep.scene_obs.push(self.env.scene_obs());
        self.state.clear();
        self.env.state().write_flat(&mut self.state);
        self.ep.sim_state.extend_from_slice(&self.state);
        // The action really executed is recorded (with sim.random_action_prob, sometimes a random one).
        let action = self.noise.apply(action);
        let clipped: [f64; 7] = std::array::from_fn(|k| {
            if k == 6 { if action[6] >= 0.0 { 1.0 } else { -1.0 } } else { action[k].clamp(-1.0, 1.0) }
        });
        self.ep.rel_actions.push(clipped);
        self.env.step(&clipped)?;
        let o = self.env.robot_obs();
        self.ep.actions.push([o[0], o[1], o[2], o[3], o[4], o[5], clipped[6]]);
        self.progress.frames.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }
}

/// Chooses the next plan: a random feasible task (or putting a held block down), sometimes idle.
fn choose(env: &Env, rng: &mut ChaCha8Rng) -> Option<Plan> {
    let ctx = Ctx::new(env);
    let mut options: Vec<Plan> = (0..TASKS.len()).filter_map(|t| plan(t, &ctx, rng)).collect();
    if let Some(p) = plan_put_down(&ctx, rng) {
        options.push(p);
    }
    if options.is_empty() {
        return None;
    }
    let k = rng.random_range(0..options.len());
    Some(options.swap_remove(k))
}

/// Generates one episode of `cfg.episode_frames` frames (fewer if the scene gets stuck).
pub fn generate_episode(
    env: &mut Env,
    cfg: &Config,
    index: usize,
    seed: u64,
    progress: &Progress,
) -> Result<EpisodeData, SimError> {
    let c = &cfg.collect;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let poses = sample_block_poses(env.scene(), rng.random());
    let art = Articulation {
        slide: if rng.random_bool(0.5) { 0.0 } else { 0.28 },
        drawer: if rng.random_bool(0.5) { 0.0 } else { 0.22 },
        led: rng.random_bool(0.5),
        bulb: rng.random_bool(0.5),
    };
    env.reset_with(&poses, &art);
    let mut ep = EpisodeData {
        index,
        seed,
        static_size: c.static_size,
        gripper_size: c.gripper_size,
        sim_state_len: SimState::flat_len(env.physics_state_len()),
        ..Default::default()
    };
    let render = env.new_images()?;
    let resize_static = Resizer::new(render.static_size, c.static_size);
    let resize_gripper = Resizer::new(render.gripper_size, c.gripper_size);
    let mut rec = Recorder {
        env,
        ep: &mut ep,
        render,
        resize_static,
        resize_gripper,
        state: Vec::new(),
        limit: c.episode_frames,
        progress,
        noise: RandomActions::new(cfg.sim.random_action_prob, seed),
    };
    let scale = (cfg.sim.max_rel_pos, cfg.sim.max_rel_orn);
    let mut stuck = 0;
    while !rec.full() && stuck < 5 {
        let start_frame = rec.ep.len();
        let start: SceneInfo = rec.env.info();
        if Ctx::new(rec.env).sym.blocks.contains(&Loc::Lost) && rng.random_bool(0.02) {
            break; // a block fell off: end the episode, as an operator would reset
        }
        let idle = rng.random_bool(c.idle_prob);
        let next = if idle { None } else { choose(rec.env, &mut rng) };
        let style = Style::sample(&mut rng);
        let mut t = Teleop::new(&mut rec, &mut rng, style, scale);
        let outcome = match &next {
            Some(p) => t.execute(p).map(|_| ()),
            None => t.idle(),
        };
        match outcome {
            Ok(()) => {}
            Err(SimError::BadAction { reason, .. }) if reason == FULL => {}
            Err(e) => return Err(e),
        }
        if next.is_some() {
            rec.ep.skills_attempted += 1;
            stuck = 0;
        } else if !idle {
            stuck += 1;
        }
        let end_frame = rec.ep.len();
        if end_frame > start_frame {
            let done = completed_tasks(&start, &rec.env.info());
            if !done.is_empty() {
                rec.ep.annotations.push((start_frame, end_frame, done.0));
                progress.tasks.fetch_add(done.len() as usize, Ordering::Relaxed);
            }
        }
    }
    Ok(ep)
}

/// What `collect` did.
#[derive(Debug, Clone)]
pub struct CollectSummary {
    pub dir: PathBuf,
    pub episodes: usize,
    pub frames: usize,
    pub annotated_tasks: usize,
    pub pairs: [usize; 3],
    pub replaced_workers: usize,
    pub seconds: f64,
}

/// Collects play data into `dir` (see `dtamp collect --help`).
pub fn collect(
    cfg: &Config,
    dir: &Path,
    frames: usize,
    workers: usize,
    seed: u64,
    resume: bool,
    show_progress: bool,
) -> Result<CollectSummary> {
    let t0 = std::time::Instant::now();
    let c = cfg.collect.clone();
    if dir.join(crate::data::store::META_FILE).exists() {
        bail!("{} already holds a complete dataset; choose another --out or delete it", dir.display());
    }
    let existing = complete_episodes(dir);
    if !existing.is_empty() && !resume {
        bail!(
            "{} holds {} episodes of an unfinished collection: pass --resume to continue it, or delete the folder",
            dir.display(),
            existing.len()
        );
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let n_episodes = frames.div_ceil(c.episode_frames).max(1);
    let todo: Vec<usize> = (0..n_episodes).filter(|e| !existing.contains(e)).collect();

    let scene = Scene::load(cfg.render.static_size.max(cfg.render.gripper_size))?;
    let factory: EnvFactory = {
        let scene = Arc::clone(&scene);
        let cfg = cfg.clone();
        Arc::new(move |_| Env::with_renderer(Arc::clone(&scene), &cfg))
    };
    let pool = EnvPool::new(workers, factory);
    let progress = Arc::new(Progress::default());
    let bar = crate::cli::progress_bar(frames as u64, show_progress, "collect");
    let done_before: usize = existing.iter().filter_map(|&e| episode_len(dir, e).ok()).sum();
    progress.frames.store(done_before, Ordering::Relaxed);

    let mut failures = Vec::new();
    let job_cfg = cfg.clone();
    let job_progress = Arc::clone(&progress);
    let mut written = 0;
    pool.map_streaming(
        todo.clone(),
        move |env, e| generate_episode(env, &job_cfg, e, episode_seed(seed, e), &job_progress),
        |k, r| match r {
            Ok(ep) => match write_episode(dir, &ep, c.deflate) {
                Ok(_) => written += 1,
                Err(err) => failures.push(format!("episode {}: {err}", todo[k])),
            },
            Err(err) => failures.push(format!("episode {}: {err}", todo[k])),
        },
        || {
            bar.set_position(progress.frames.load(Ordering::Relaxed) as u64);
            bar.set_message(format!("tasks done {}", progress.tasks.load(Ordering::Relaxed)));
        },
    );
    bar.finish_and_clear();
    if !failures.is_empty() {
        // Failed episodes are reported; finished ones are kept. A rerun with --resume redoes them.
        bail!(
            "{} of {} episodes failed (the others are saved; rerun with --resume):\n  {}",
            failures.len(),
            todo.len(),
            failures.join("\n  ")
        );
    }
    let meta = finalize(cfg, dir, n_episodes, seed, &pool, show_progress)?;
    let annotated = meta.annotations.iter().map(|a| a.2.count_ones() as usize).sum();
    let mut pairs = [0; 3];
    for p in &meta.pairs {
        pairs[p.n_tasks as usize - 1] += 1;
    }
    let _ = written;
    Ok(CollectSummary {
        dir: dir.to_path_buf(),
        episodes: meta.episodes.len(),
        frames: meta.frames(),
        annotated_tasks: annotated,
        pairs,
        replaced_workers: pool.replaced(),
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// The seed of episode `e` of a collection with base seed `seed`.
pub fn episode_seed(seed: u64, e: usize) -> u64 {
    seed.wrapping_mul(1_000_003).wrapping_add(e as u64)
}

fn episode_len(dir: &Path, e: usize) -> Result<usize, StoreError> {
    let path = dir.join(crate::data::store::episode_file_name(e));
    let f = hdf5::File::open(&path)
        .map_err(|err| StoreError::Hdf5 { file: path.display().to_string(), message: err.to_string() })?;
    f.attr("frames")
        .and_then(|a| a.read_scalar::<u64>())
        .map(|v| v as usize)
        .map_err(|_| StoreError::Missing { file: path.display().to_string(), name: "attribute frames".into() })
}

/// Splits episodes into train/validation, gathers the task annotations of every episode and builds
/// the pair index of the validation episodes; writes `dataset.h5`.
fn finalize(cfg: &Config, dir: &Path, n_episodes: usize, seed: u64, pool: &EnvPool, show: bool) -> Result<Meta> {
    let c = &cfg.collect;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5151);
    let n_val =
        ((n_episodes as f64 * c.validation_fraction).round() as usize).clamp(usize::from(n_episodes > 1), n_episodes);
    let mut order: Vec<usize> = (0..n_episodes).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, rng.random_range(0..=i));
    }
    let val: std::collections::BTreeSet<usize> = order[..n_val].iter().copied().collect();
    let mut episodes = Vec::with_capacity(n_episodes);
    let mut start = 0;
    for e in 0..n_episodes {
        let len = episode_len(dir, e)?;
        episodes.push(EpisodeEntry { index: e, start, len, validation: val.contains(&e) });
        start += len;
    }
    // Per-frame scene info from the recorded states, on the pool's environments.
    let bar = crate::cli::progress_bar(n_episodes as u64, show, "index");
    let jobs: Vec<(usize, usize, bool)> = episodes.iter().map(|e| (e.index, e.start, e.validation)).collect();
    let d = dir.to_path_buf();
    let max_len = c.pair_max_len;
    let mut annotations = Vec::new();
    let mut pairs = Vec::new();
    let mut failures = Vec::new();
    pool.map_streaming(
        jobs,
        move |env, (e, offset, validation)| {
            let ep =
                read_episode(&d, e).map_err(|err| SimError::BadAction { action: vec![], reason: err.to_string() })?;
            let ann: Vec<(usize, usize, u64)> =
                ep.annotations.iter().map(|&(a, b, t)| (a + offset, b + offset, t)).collect();
            let pairs = if validation {
                let infos = episode_infos(env, &ep)?;
                episode_pairs(&infos, offset, max_len)
            } else {
                Vec::new()
            };
            Ok((ann, pairs))
        },
        |k, r| {
            bar.inc(1);
            match r {
                Ok((a, p)) => {
                    annotations.extend(a);
                    pairs.extend(p);
                }
                Err(err) => failures.push(format!("episode {k}: {err}")),
            }
        },
        || {},
    );
    bar.finish_and_clear();
    if !failures.is_empty() {
        bail!("indexing failed: {}", failures.join("; "));
    }
    annotations.sort_unstable();
    pairs.sort_unstable_by_key(|p| (p.n_tasks, p.end - p.start, p.start));
    let meta = Meta {
        episodes,
        annotations,
        pairs,
        static_size: c.static_size,
        gripper_size: c.gripper_size,
        sim_state_len: SimState::flat_len(Env::new(Scene::load(16)?, cfg).physics_state_len()),
        seed,
        config: cfg.to_toml(),
        pair_max_len: max_len,
    };
    write_meta(dir, &meta)?;
    Ok(meta)
}

/// Scene info of every frame of an episode, by restoring its recorded states.
pub fn episode_infos(env: &mut Env, ep: &EpisodeData) -> Result<Vec<SceneInfo>, SimError> {
    let n = env.physics_state_len();
    (0..ep.len())
        .map(|i| {
            let s = SimState::from_flat(&ep.sim_state[i * ep.sim_state_len..(i + 1) * ep.sim_state_len], n)?;
            env.reset_to(&s)?;
            Ok(env.info())
        })
        .collect()
}

/// Default collection settings in use (for messages).
pub fn describe(c: &CollectConfig) -> String {
    format!(
        "{} frames per episode, images {}×{} static / {}×{} gripper, {:.0}% validation episodes",
        c.episode_frames,
        c.static_size,
        c.static_size,
        c.gripper_size,
        c.gripper_size,
        100.0 * c.validation_fraction
    )
}
