//! Play-data collection: long continuous episodes of scripted teleoperation (feasible tasks one
//! after another, the least practised first, no resets in between, play-like variation, failed
//! attempts left in), recorded frame by frame and written to the HDF5 store by an `EnvPool`.
//! `frames` of training play, then `validation_frames` of validation play in episodes of its own.

use super::chooser::{Practice, choose};
use super::pair_starts;
use super::skills::Ctx;
use super::symbolic::Loc;
use super::teleop::{Actuator, Style, Teleop};
use crate::config::{ActionLabel, CollectConfig, Config};
use crate::data::index::{episode_pairs, window_pairs};
use crate::data::resize::Resizer;
use crate::data::store::{
    EpisodeData, EpisodeEntry, Meta, StoreError, Window, WindowKind, complete_episodes, read_episode, scene_id,
    write_episode, write_meta,
};
use crate::sim::env::{Articulation, Images, Surface, sample_block_poses_on};
use crate::sim::noise::RandomActions;
use crate::sim::pool::{EnvFactory, EnvPool};
use crate::sim::tasks::{SceneInfo, TASKS, completed_tasks};
use crate::sim::{Env, Scene, SimError, SimState};
use anyhow::{Result, bail};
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
    label: ActionLabel,
    scale: (f64, f64),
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

    fn act(&mut self, action: &[f64; 7], clean: &[f64; 7]) -> Result<(), SimError> {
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
        let before = self.env.robot_obs();
        self.ep.robot_obs.push(before);
        self.ep.scene_obs.push(self.env.scene_obs());
        self.state.clear();
        self.env.state().write_flat(&mut self.state);
        self.ep.sim_state.extend_from_slice(&self.state);
        // The action really executed (with sim.random_action_prob, sometimes a random one).
        let executed = clip(&self.noise.apply(action));
        self.ep.exec_actions.push(executed);
        self.env.step(&executed)?;
        let after = self.env.robot_obs();
        self.ep.rel_actions.push(match self.label {
            ActionLabel::Executed => executed,
            ActionLabel::Clean => clip(clean),
            ActionLabel::Measured => measured_action(&before, &after, executed[6], self.scale),
        });
        self.ep.actions.push([after[0], after[1], after[2], after[3], after[4], after[5], executed[6]]);
        self.progress.frames.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }
}

/// A relative action as the controller takes it: end-effector dims in [−1, 1], gripper ±1.
fn clip(a: &[f64; 7]) -> [f64; 7] {
    std::array::from_fn(|k| if k == 6 { if a[6] >= 0.0 { 1.0 } else { -1.0 } } else { a[k].clamp(-1.0, 1.0) })
}

/// CALVIN's `rel_actions` from two consecutive measured poses (`robot_obs`): the TCP displacement
/// over `max_rel_pos`, the wrapped Euler difference over `max_rel_orn`, clipped to [−1, 1].
pub fn measured_action(before: &[f64], after: &[f64], gripper: f64, scale: (f64, f64)) -> [f64; 7] {
    let mut a = [0.0; 7];
    for k in 0..3 {
        a[k] = ((after[k] - before[k]) / scale.0).clamp(-1.0, 1.0);
        a[k + 3] = (crate::sim::math::wrap_to_pi(after[k + 3] - before[k + 3]) / scale.1).clamp(-1.0, 1.0);
    }
    a[6] = gripper;
    a
}

/// Where play episodes start their blocks: CALVIN's surfaces (`sim::env::SURFACES`) cut to where
/// the scripted hand can take a block in any orientation (the table in front of the cabinet, the
/// front of the shelf), so that no block is out of play from the first frame.
pub const PLAY_SURFACES: [Surface; 3] = [
    Surface { name: "table", min: [0.00, -0.15], max: [0.33, -0.08] },
    Surface { name: "slider_left", min: [-0.32, 0.05], max: [-0.16, 0.07] },
    Surface { name: "slider_right", min: [-0.05, 0.05], max: [0.13, 0.07] },
];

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
    let poses = sample_block_poses_on(env.scene(), rng.random(), &PLAY_SURFACES);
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
    let scale = (cfg.sim.max_rel_pos, cfg.sim.max_rel_orn);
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
        label: c.action_label,
        scale,
    };
    let mut practice = Practice { tasks: [0.0; TASKS.len()] };
    // The last task the operator completed.
    let mut last_task: Option<usize> = None;
    let mut stuck = 0;
    while !rec.full() && stuck < 5 {
        let start_frame = rec.ep.len();
        let start: SceneInfo = rec.env.info();
        if Ctx::new(rec.env).sym.blocks.contains(&Loc::Lost) && rng.random_bool(0.02) {
            break; // a block fell off: end the episode, as an operator would reset
        }
        let idle = rng.random_bool(c.idle_prob);
        let next = if idle { None } else { choose(rec.env, &mut rng, &practice, last_task) };
        let style = Style::sample(&mut rng);
        let mut t = Teleop::new(&mut rec, &mut rng, style, scale);
        let outcome = match &next {
            Some((_, p)) => t.execute(p).map(|_| ()),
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
            let (kind, task) = match &next {
                Some((Some(t), _)) => (WindowKind::Task, Some(*t)),
                Some((None, _)) => (WindowKind::PutDown, None),
                None => (WindowKind::Idle, None),
            };
            let w = Window { start: start_frame, end: end_frame, kind, task, done: done.0 };
            if let Some(t) = task {
                practice.tasks[t] += if w.confirmed() { 1.0 } else { 0.5 };
                if w.confirmed() {
                    last_task = Some(t);
                }
            }
            rec.ep.windows.push(w);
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
    /// Reference-protocol pairs per number of tasks.
    pub pairs: [usize; 3],
    /// Window-protocol pairs (events) per number of tasks.
    pub window_pairs: [usize; 3],
    pub replaced_workers: usize,
    pub seconds: f64,
}

/// Collects play data into `dir` (see `dtamp collect --help`): `frames` of training play, then
/// `collect.validation_frames` of validation play.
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
    // One writer per dataset folder (the lock creates the folder).
    let _lock = crate::util::lock::FolderLock::acquire(dir, "collect")?;
    let existing = complete_episodes(dir);
    if !existing.is_empty() && !resume {
        bail!(
            "{} holds {} episodes of an unfinished collection: pass --resume to continue it, or delete the folder",
            dir.display(),
            existing.len()
        );
    }
    let n_train = frames.div_ceil(c.episode_frames).max(1);
    let n_episodes = n_train + c.validation_frames.div_ceil(c.episode_frames).max(1);
    if existing.is_empty() {
        super::manifest::write(dir, cfg, seed)?;
    } else {
        super::manifest::check_resume(dir, cfg, seed)?;
        if let Some(&e) = existing.iter().find(|&&e| e >= n_episodes) {
            bail!(
                "{} holds episode {e}, beyond the {n_episodes} episodes of this config's collection: resume it \
                 with the config it was started with",
                dir.display()
            );
        }
    }
    let todo: Vec<usize> = (0..n_episodes).filter(|e| !existing.contains(e)).collect();

    let scene = Scene::load(cfg.render.static_size.max(cfg.render.gripper_size))?;
    let factory: EnvFactory = {
        let scene = Arc::clone(&scene);
        let cfg = cfg.clone();
        Arc::new(move |_| Env::with_renderer(Arc::clone(&scene), &cfg.sim, &cfg.render))
    };
    let pool = EnvPool::new(workers, factory);
    let progress = Arc::new(Progress::default());
    let bar = crate::util::progress_bar((frames + c.validation_frames) as u64, show_progress, "collect");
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
    let meta = finalize(cfg, dir, n_train, n_episodes, seed, &pool, show_progress)?;
    let annotated = meta.annotations.iter().map(|a| a.2.count_ones() as usize).sum();
    let count = |pairs: &[crate::data::store::Pair]| {
        let mut n = [0; 3];
        for p in pairs {
            n[p.n_tasks as usize - 1] += 1;
        }
        n
    };
    let _ = written;
    Ok(CollectSummary {
        dir: dir.to_path_buf(),
        episodes: meta.episodes.len(),
        frames: meta.frames(),
        annotated_tasks: annotated,
        pairs: count(&meta.pairs),
        window_pairs: count(&meta.window_pairs),
        replaced_workers: pool.replaced(),
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Whether `dir` holds an unfinished collection (episodes or its manifest) to resume; an error for a
/// folder that holds other files, which a collection would mix with its own.
pub fn check_unfinished(dir: &Path) -> Result<bool> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Ok(false) };
    let names: Vec<String> = entries.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    let ours = |n: &String| {
        n == super::manifest::MANIFEST_FILE
            || n == crate::util::lock::LOCK_FILE
            || *n == format!("{}.tmp", crate::data::store::META_FILE)
            || (n.starts_with("episode_") && (n.ends_with(".h5") || n.ends_with(".h5.tmp")))
    };
    if let Some(other) = names.iter().find(|n| !ours(n)) {
        bail!(
            "{}: not a dataset folder (it holds {other:?} and no dataset.h5): point train.dataset at an empty or \
             missing folder to collect one there",
            dir.display()
        );
    }
    Ok(names.iter().any(|n| n != crate::util::lock::LOCK_FILE))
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

/// Marks episodes `n_train..` as validation, gathers the task annotations and windows of every
/// episode and builds both pair indexes of the validation episodes; writes `dataset.h5`.
fn finalize(
    cfg: &Config,
    dir: &Path,
    n_train: usize,
    n_episodes: usize,
    seed: u64,
    pool: &EnvPool,
    show: bool,
) -> Result<Meta> {
    let c = &cfg.collect;
    let mut episodes = Vec::with_capacity(n_episodes);
    let mut start = 0;
    for e in 0..n_episodes {
        let len = episode_len(dir, e)?;
        episodes.push(EpisodeEntry { index: e, start, len, validation: e >= n_train });
        start += len;
    }
    // Per-frame scene info from the recorded states, on the pool's environments.
    let bar = crate::util::progress_bar(n_episodes as u64, show, "index");
    let jobs: Vec<(usize, usize, bool)> = episodes.iter().map(|e| (e.index, e.start, e.validation)).collect();
    let d = dir.to_path_buf();
    let (max_len, min_dist) = (c.pair_max_len, c.pair_min_dist);
    let mut annotations = Vec::new();
    let mut windows = Vec::new();
    let mut pairs = Vec::new();
    let mut wpairs = Vec::new();
    let mut failures = Vec::new();
    pool.map_streaming(
        jobs,
        move |env, (e, offset, validation)| {
            let ep =
                read_episode(&d, e).map_err(|err| SimError::BadAction { action: vec![], reason: err.to_string() })?;
            let ann: Vec<(usize, usize, u64)> =
                ep.annotations.iter().map(|&(a, b, t)| (a + offset, b + offset, t)).collect();
            let win: Vec<Window> = ep.windows.iter().map(|w| w.shifted(offset)).collect();
            if !validation {
                return Ok((ann, win, Vec::new(), Vec::new()));
            }
            let infos = episode_infos(env, &ep)?;
            let n = env.physics_state_len();
            let tests = ep
                .windows
                .iter()
                .map(|w| {
                    let flat = &ep.sim_state[w.start * ep.sim_state_len..(w.start + 1) * ep.sim_state_len];
                    pair_starts::is_test(env, w, &infos, &SimState::from_flat(flat, n)?, min_dist)
                })
                .collect::<Result<Vec<bool>, SimError>>()?;
            let wp = window_pairs(&infos, &ep.windows, &tests, offset, max_len);
            Ok((ann, win, episode_pairs(&infos, offset, max_len), wp))
        },
        |k, r| {
            bar.inc(1);
            match r {
                Ok((a, w, p, wp)) => {
                    annotations.extend(a);
                    windows.extend(w);
                    pairs.extend(p);
                    wpairs.extend(wp);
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
    windows.sort_unstable_by_key(|w| (w.start, w.end));
    pairs.sort_unstable_by_key(|p| (p.n_tasks, p.end - p.start, p.start));
    wpairs.sort_unstable_by_key(|p| (p.n_tasks, p.start));
    let meta = Meta {
        episodes,
        annotations,
        windows,
        pairs,
        window_pairs: wpairs,
        scene_id: scene_id(),
        static_size: c.static_size,
        gripper_size: c.gripper_size,
        sim_state_len: SimState::flat_len(Env::new(Scene::load(16)?, &cfg.sim).physics_state_len()),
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
        "{} frames per episode, images {}×{} static / {}×{} gripper, {} validation frames, action labels {:?}",
        c.episode_frames,
        c.static_size,
        c.static_size,
        c.gripper_size,
        c.gripper_size,
        c.validation_frames,
        c.action_label
    )
}
