//! Play data: the HDF5 store, the pool, collection, replay and the evaluation pair index.

use dtamp::config::Config;
use dtamp::data::store::{self, Dataset, StoreError};
use dtamp::play::collect::{Progress, collect, generate_episode};
use dtamp::sim::pool::{EnvFactory, EnvPool, JobError};
use dtamp::sim::tasks::{TaskSet, completed_tasks};
use dtamp::sim::{Env, Scene, SimState};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The tiny configuration with one episode of validation play (300 frames).
fn tiny() -> Config {
    let mut cfg = Config::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.toml"))).unwrap();
    cfg.collect.validation_frames = 300;
    cfg
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dtamp-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn episode(cfg: &Config, index: usize, seed: u64) -> store::EpisodeData {
    let scene = Scene::load(64).unwrap();
    let mut env = Env::with_renderer(scene, &cfg.sim, &cfg.render).unwrap();
    generate_episode(&mut env, cfg, index, seed, &Progress::default()).unwrap()
}

#[test]
fn episode_round_trip_is_bit_exact() {
    let mut cfg = tiny();
    cfg.collect.episode_frames = 120;
    let ep = episode(&cfg, 3, 42);
    assert_eq!(ep.len(), 120);
    assert_eq!(ep.rgb_static.len(), 120 * 16 * 16 * 3);
    let dir = temp_dir("roundtrip");
    let path = store::write_episode(&dir, &ep, 1).unwrap();
    assert!(path.ends_with("episode_00003.h5"));
    assert!(!dir.join("episode_00003.h5.tmp").exists(), "the temp file was renamed");
    let back = store::read_episode(&dir, 3).unwrap();
    assert_eq!(back, ep, "write → read is bit-exact");
}

#[test]
fn damaged_files_give_errors_naming_the_file() {
    let mut cfg = tiny();
    cfg.collect.episode_frames = 60;
    let ep = episode(&cfg, 0, 1);
    let dir = temp_dir("damaged");
    let path = store::write_episode(&dir, &ep, 1).unwrap();
    // Missing dataset.h5: the collection reads as incomplete.
    let err = Dataset::open(&dir).err().expect("incomplete");
    assert!(matches!(err, StoreError::Incomplete { .. }) && err.to_string().contains("--resume"), "{err}");
    // Truncated episode file.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 3]).unwrap();
    let err = store::read_episode(&dir, 0).unwrap_err().to_string();
    assert!(err.contains("episode_00000.h5"), "{err}");
    // A file that is not HDF5 at all.
    std::fs::write(&path, b"not an hdf5 file").unwrap();
    let err = store::read_episode(&dir, 0).unwrap_err().to_string();
    assert!(err.contains("episode_00000.h5"), "{err}");
    // A missing dataset, and a schema mismatch.
    let f = hdf5::File::create(&path).unwrap();
    f.new_attr::<u64>().create("schema_version").unwrap().write_scalar(&(store::SCHEMA_VERSION as u64)).unwrap();
    f.new_attr::<u64>().create("frames").unwrap().write_scalar(&5u64).unwrap();
    drop(f);
    let err = store::read_episode(&dir, 0).unwrap_err();
    assert!(matches!(&err, StoreError::Missing { name, .. } if name == "robot_obs"), "{err}");
    assert!(err.to_string().contains("episode_00000.h5"));
    let f = hdf5::File::create(&path).unwrap();
    f.new_attr::<u64>().create("schema_version").unwrap().write_scalar(&99u64).unwrap();
    drop(f);
    let err = store::read_episode(&dir, 0).unwrap_err();
    assert!(matches!(err, StoreError::Schema { got: 99, .. }), "{err}");
    assert!(err.to_string().contains("episode_00000.h5") && err.to_string().contains("99"));
    // A dataset of the old schema (1: no windows, no executed actions) says how to re-collect.
    let f = hdf5::File::create(dir.join("dataset.h5")).unwrap();
    f.new_attr::<u64>().create("schema_version").unwrap().write_scalar(&1u64).unwrap();
    drop(f);
    let err = Dataset::open(&dir).err().expect("old schema").to_string();
    assert!(err.contains("dataset.h5") && err.contains("schema version 1") && err.contains("re-collect"), "{err}");
    assert!(err.contains("dtamp collect"), "{err}");
}

#[test]
fn a_crashing_worker_is_replaced_and_the_run_completes() {
    let cfg = tiny();
    let scene = Scene::load(64).unwrap();
    let factory: EnvFactory = {
        let cfg = cfg.clone();
        Arc::new(move |_| Ok(Env::new(Arc::clone(&scene), &cfg.sim)))
    };
    let pool = EnvPool::new(2, factory);
    let results = pool.map((0..8u64).collect(), |env, i| {
        if i == 3 {
            panic!("deliberate crash in job {i}");
        }
        env.reset(i);
        for _ in 0..5 {
            env.step(&[0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])?;
        }
        Ok(i * 10)
    });
    assert_eq!(results.len(), 8);
    for (i, r) in results.iter().enumerate() {
        if i == 3 {
            assert!(matches!(r, Err(JobError::Panicked { message, .. }) if message.contains("deliberate")), "{r:?}");
        } else {
            assert_eq!(r.as_ref().unwrap(), &(i as u64 * 10));
        }
    }
    assert_eq!(pool.replaced(), 1, "the crashed worker's environment was rebuilt");
    // The pool keeps working.
    let again = pool.map(vec![1u64, 2, 3], |env, i| {
        env.reset(i);
        Ok(env.scene_obs()[6])
    });
    assert!(again.iter().all(|r| r.is_ok()));
}

fn collected(name: &str) -> (Config, PathBuf) {
    let cfg = tiny();
    let dir = temp_dir(name);
    // One episode of training play, then collect.validation_frames = 300 of validation play.
    let s = collect(&cfg, &dir, 300, 2, 7, false, false).unwrap();
    assert_eq!(s.episodes, 2);
    assert_eq!(s.frames, 600);
    (cfg, dir)
}

#[test]
fn collection_replays_and_indexes_correctly() {
    let (cfg, dir) = collected("collect");
    let mut ds = Dataset::open(&dir).unwrap();
    assert_eq!(ds.frames(), 600);
    assert_eq!(ds.meta.episodes.iter().filter(|e| e.validation).count(), 1);
    assert!(ds.meta.episodes[1].validation, "validation play comes after the training play");
    assert_eq!(ds.meta.scene_id, store::scene_id());
    assert!(!ds.meta.annotations.is_empty(), "some tasks were completed");
    assert!(ds.meta.config.contains("episode_frames = 300"));
    // Random frame access from the files equals the all-in-RAM mode.
    let px = ds.meta.static_size as usize;
    let mut a = vec![0u8; px * px * 3];
    let mut b = vec![0u8; px * px * 3];
    ds.static_image(451, &mut a).unwrap();
    let low = ds.low(451).unwrap();
    ds.load_all().unwrap();
    ds.static_image(451, &mut b).unwrap();
    assert_eq!(a, b);
    assert_eq!(ds.low(451).unwrap(), low);
    assert!(ds.low(600).is_err(), "out of range");

    // Replay: reset to the first recorded state, re-execute the executed relative actions; the
    // simulator is deterministic, so every state and every annotated task is reproduced.
    let scene = Scene::load(64).unwrap();
    let mut env = Env::new(scene, &cfg.sim);
    let n = env.physics_state_len();
    for ep in &ds.meta.episodes {
        let first = ds.low(ep.start).unwrap();
        env.reset_to(&SimState::from_flat(&first.sim_state, n).unwrap()).unwrap();
        let mut infos = vec![env.info()];
        for t in 0..ep.len - 1 {
            let f = ds.low(ep.start + t).unwrap();
            env.step(&f.exec_action).unwrap();
            assert_eq!(f.rel_action, f.exec_action, "action_label = executed: the labels are the executed commands");
            let next = ds.low(ep.start + t + 1).unwrap();
            assert_eq!(env.state().to_flat(), next.sim_state, "episode {} diverged at frame {}", ep.index, t + 1);
            infos.push(env.info());
        }
        for &(s, e, mask) in ds.meta.annotations.iter().filter(|a| a.0 >= ep.start && a.1 < ep.start + ep.len) {
            let got = completed_tasks(&infos[s - ep.start], &infos[e - ep.start]);
            assert_eq!(got, TaskSet(mask), "annotation {s}..{e}");
        }
        // The windows tile the episode, in order, and carry the oracle's verdict.
        let wins: Vec<_> =
            ds.meta.windows.iter().filter(|w| w.start >= ep.start && w.start < ep.start + ep.len).collect();
        assert!(!wins.is_empty());
        assert_eq!(wins[0].start, ep.start);
        for pair in wins.windows(2) {
            assert_eq!(pair[0].end, pair[1].start, "windows are contiguous");
        }
        for w in wins.iter().filter(|w| w.end < ep.start + ep.len) {
            assert_eq!(completed_tasks(&infos[w.start - ep.start], &infos[w.end - ep.start]), TaskSet(w.done));
        }
    }

    // Every window pair starts at a confirmed task window of a validation episode.
    let val: Vec<_> = ds.meta.episodes.iter().filter(|e| e.validation).cloned().collect();
    for p in &ds.meta.window_pairs {
        assert!(val.iter().any(|e| p.start >= e.start && p.end < e.start + e.len));
        let w = ds.meta.windows.iter().find(|w| w.start == p.start).expect("a pair starts at a window");
        assert!(w.confirmed() && TaskSet(p.tasks).contains(w.task.unwrap()), "{w:?} {p:?}");
    }
    // Every stored pair (both protocols) is a validation pair whose verdict has exactly n tasks.
    assert!(!ds.meta.pairs.is_empty());
    for p in ds.meta.pairs.iter().step_by(7).chain(&ds.meta.window_pairs) {
        assert!(val.iter().any(|e| p.start >= e.start && p.end < e.start + e.len));
        assert!(p.end - p.start > 10 && p.end - p.start < ds.meta.pair_max_len[p.n_tasks as usize - 1]);
        let info = |g: usize, env: &mut Env| {
            env.reset_to(&SimState::from_flat(&ds.low(g).unwrap().sim_state, n).unwrap()).unwrap();
            env.info()
        };
        let (s, e) = (info(p.start, &mut env), info(p.end, &mut env));
        let t = completed_tasks(&s, &e);
        assert_eq!(t, TaskSet(p.tasks));
        assert_eq!(t.len(), p.n_tasks);
        assert!((1..=3).contains(&p.n_tasks));
    }
}

#[test]
fn an_interrupted_collection_never_reads_as_complete_and_resumes() {
    let cfg = tiny();
    let dir = temp_dir("resume");
    // Simulate an interruption: one finished episode, one half-written temp file, no dataset.h5.
    let ep = episode(&cfg, 0, dtamp::play::collect::episode_seed(9, 0));
    store::write_episode(&dir, &ep, 1).unwrap();
    std::fs::write(dir.join("episode_00001.h5.tmp"), b"partial").unwrap();
    assert!(matches!(Dataset::open(&dir), Err(StoreError::Incomplete { .. })));
    let err = collect(&cfg, &dir, 300, 2, 9, false, false).unwrap_err().to_string();
    assert!(err.contains("--resume"), "{err}");
    let s = collect(&cfg, &dir, 300, 2, 9, true, false).unwrap();
    assert_eq!(s.episodes, 2);
    let ds = Dataset::open(&dir).unwrap();
    assert_eq!(ds.frames(), 600);
    // The resumed run equals an uninterrupted one (episodes are seeded by their index).
    let full = temp_dir("resume-full");
    collect(&cfg, &full, 300, 2, 9, false, false).unwrap();
    assert_eq!(store::read_episode(&dir, 1).unwrap(), store::read_episode(&full, 1).unwrap());
    assert!(collect(&cfg, &dir, 300, 2, 9, true, false).is_err(), "a complete dataset is not overwritten");
}
