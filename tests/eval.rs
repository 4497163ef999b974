//! The evaluation harness: the replay agent re-executes recorded pairs (a check of resets, goal
//! rendering, the oracle and horizons), and bad input gives clear errors.

use dtamp::agent::factory::replay_agent;
use dtamp::config::{AgentKind, Config, Protocol};
use dtamp::data::store::Dataset;
use dtamp::eval::rollout::run_rollouts;
use dtamp::eval::{EvalOpts, select_pairs, specs};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn tiny() -> Config {
    let mut cfg = Config::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.toml"))).unwrap();
    cfg.collect.static_size = 16;
    cfg.collect.gripper_size = 16;
    // Horizons that fit every indexed pair (the dataset keeps this config: the trivial agents use it).
    cfg.eval.horizons = cfg.collect.pair_max_len;
    cfg
}

/// A small dataset with two validation episodes, collected once for all tests of this file.
fn dataset() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("dtamp-eval-data-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dtamp::play::collect::collect(&tiny(), &dir, 1200, 2, 7, false, false).unwrap();
        dir
    })
}

#[test]
fn the_replay_agent_succeeds_on_nearly_every_pair() {
    let ds = Dataset::open(dataset()).unwrap();
    let mut cfg = tiny();
    cfg.eval.tasks = vec![1, 2, 3];
    cfg.eval.rollouts = Some(1000);
    // Long enough for every recorded pair (the index keeps pairs up to these lengths).
    cfg.eval.horizons = cfg.collect.pair_max_len;
    cfg.eval.batch = 8;
    let select = |protocol| -> Vec<_> {
        cfg.eval
            .tasks
            .iter()
            .flat_map(|&n| {
                let mut e = cfg.eval.clone();
                e.tasks = vec![n];
                e.protocol = protocol;
                select_pairs(&ds, &e, None).unwrap_or_default()
            })
            .collect()
    };
    let windows = select(Protocol::Windows);
    assert!(!windows.is_empty(), "the validation play has window pairs");
    let pairs: Vec<_> = select(Protocol::Reference).into_iter().chain(windows).collect();
    assert!(pairs.len() >= 10, "the dataset has {} pairs; the test needs some", pairs.len());
    let mut agent = replay_agent(&ds, &pairs).unwrap();
    let records = run_rollouts(&cfg, &ds, &specs(&pairs, &cfg.eval, 0), &mut agent, false).unwrap();
    let ok = records.iter().filter(|r| r.success).count();
    assert!(ok * 100 >= 95 * records.len(), "replay succeeded on {ok} of {} pairs", records.len());
    for (r, p) in records.iter().zip(&pairs) {
        assert_eq!((r.start, r.end), (p.start, p.end), "records come back in pair order");
        if r.success {
            assert!(r.steps <= p.end - p.start, "a replay succeeds by the pair's end frame");
            assert_eq!(r.completed, r.tasks);
        }
    }
}

#[test]
fn the_trivial_agents_need_no_run_and_score_the_window_pairs() {
    let out = std::env::temp_dir().join(format!("dtamp-eval-trivial-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run = |agent, dir: &str| {
        let o = EvalOpts {
            run: None,
            dataset: Some(dataset().clone()),
            agent: Some(agent),
            out: Some(out.join(dir)),
            workers: Some(2),
            rollouts: Some(1000),
            ..EvalOpts::new(PathBuf::new(), 5, dtamp::nn::device::DeviceSpec::Cpu.device())
        };
        dtamp::eval::evaluate(&o).unwrap()
    };
    let ds = Dataset::open(dataset()).unwrap();
    let n1 = ds.meta.window_pairs.iter().filter(|p| p.n_tasks == 1).count();
    let replay = run(AgentKind::Replay, "replay");
    assert_eq!(replay.eval.protocol, Protocol::Windows);
    assert_eq!(replay.by_tasks[0].rate.rollouts, n1, "every one-task window pair, once");
    assert_eq!(replay.by_tasks[0].rate.rate, 1.0, "the replay reproduces every pair");
    assert_eq!(replay.one_task.len(), 34, "the per-task table lists every task");
    assert!(replay.obs.is_none() && !replay.held_out && replay.run == "(none)");
    let zero = run(AgentKind::Zero, "zero");
    assert_eq!(zero.agent, "zero (no motion)");
    assert_eq!(zero.by_tasks[0].rate.successes, 0, "standing still completes no window pair's task");
    let random = run(AgentKind::Random, "random");
    assert_eq!(random.agent, "random");
    let again = run(AgentKind::Random, "random-again");
    let outcome = |r: &dtamp::eval::report::Report| r.rollouts.iter().map(|x| (x.success, x.steps)).collect::<Vec<_>>();
    assert_eq!(outcome(&random), outcome(&again), "the random agent is deterministic for a seed");
    for d in ["replay", "zero", "random"] {
        assert!(out.join(d).join("report.json").exists() && out.join(d).join("report.md").exists());
    }
    let md = std::fs::read_to_string(out.join("replay/report.md")).unwrap();
    assert!(md.contains("Protocol `windows`") && md.contains("One-task pairs per task"), "{md}");
    // A learned agent without a run is refused, naming what is missing.
    let o = EvalOpts {
        run: None,
        dataset: Some(dataset().clone()),
        agent: Some(AgentKind::Dtamp),
        ..EvalOpts::new(PathBuf::new(), 5, dtamp::nn::device::DeviceSpec::Cpu.device())
    };
    let err = format!("{:#}", dtamp::eval::evaluate(&o).unwrap_err());
    assert!(err.contains("--run") && err.contains("dtamp"), "{err}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_dataset_of_another_scene_or_controller_is_refused_naming_the_difference() {
    let src = Dataset::open(dataset()).unwrap();
    let copy = |name: &str, edit: &dyn Fn(&mut dtamp::data::store::Meta)| {
        let dir = std::env::temp_dir().join(format!("dtamp-eval-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        for e in &src.meta.episodes {
            let f = dtamp::data::store::episode_file_name(e.index);
            std::fs::copy(dataset().join(&f), dir.join(&f)).unwrap();
        }
        let mut meta = src.meta.clone();
        edit(&mut meta);
        dtamp::data::store::write_meta(&dir, &meta).unwrap();
        dir
    };
    let cfg = tiny();
    let scene = copy("scene", &|m| m.scene_id = "0123456789abcdef".into());
    let ds = Dataset::open(&scene).unwrap();
    let err = dtamp::eval::check_compatible(&cfg, &ds, "the held-out dataset").unwrap_err().to_string();
    assert!(err.contains("another scene") && err.contains("0123456789abcdef") && err.contains("dataset.h5"), "{err}");
    let ctrl = copy("ctrl", &|m| m.config = m.config.replace("substeps = 8", "substeps = 6"));
    let ds = Dataset::open(&ctrl).unwrap();
    let err = dtamp::eval::check_compatible(&cfg, &ds, "the held-out dataset").unwrap_err().to_string();
    assert!(err.contains("another controller") && err.contains("sim.substeps = 6"), "{err}");
    let mut big = cfg.clone();
    big.collect.static_size = 64;
    let err = dtamp::eval::check_compatible(&big, &src, "the held-out dataset").unwrap_err().to_string();
    assert!(err.contains("16 px") && err.contains("64 px"), "{err}");
    assert!(dtamp::eval::check_compatible(&cfg, &src, "the dataset").is_ok());
    // Through `evaluate --pairs-from`, before any rollout.
    let o = EvalOpts {
        run: None,
        pairs_from: Some(scene.clone()),
        agent: Some(AgentKind::Replay),
        out: Some(scene.join("out")),
        ..EvalOpts::new(PathBuf::new(), 0, dtamp::nn::device::DeviceSpec::Cpu.device())
    };
    let err = format!("{:#}", dtamp::eval::evaluate(&o).unwrap_err());
    assert!(err.contains("held-out dataset") && err.contains("another scene"), "{err}");
    assert!(!scene.join("out").exists(), "nothing was written");
    for d in [scene, ctrl] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn bad_input_gives_clear_errors() {
    let mut ds = Dataset::open(dataset()).unwrap();
    let cfg = tiny();
    // An unknown task name lists the known ones.
    let err = select_pairs(&ds, &cfg.eval, Some("open_the_fridge")).unwrap_err().to_string();
    assert!(err.contains("open_the_fridge") && err.contains("open_drawer"), "{err}");
    // An empty index names the dataset file.
    ds.meta.pairs.clear();
    ds.meta.window_pairs.clear();
    let err = select_pairs(&ds, &cfg.eval, None).unwrap_err().to_string();
    assert!(err.contains("dataset.h5") && err.contains("no pair"), "{err}");
    // A run without checkpoints names the checkpoint folder.
    let run = std::env::temp_dir().join(format!("dtamp-eval-run-{}", std::process::id()));
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("config.toml"), cfg.to_toml()).unwrap();
    let opts = EvalOpts {
        dataset: Some(dataset().clone()),
        rollouts: Some(1),
        tasks: Some(vec![1]),
        agent: Some(AgentKind::Dtamp),
        workers: Some(1),
        ..EvalOpts::new(run.clone(), 0, dtamp::nn::device::DeviceSpec::Cpu.device())
    };
    let err = format!("{:#}", dtamp::eval::evaluate(&opts).unwrap_err());
    assert!(err.contains("checkpoint") && err.contains("checkpoints"), "{err}");
    // Not a run at all.
    let err = format!("{:#}", dtamp::eval::evaluate(&EvalOpts { run: Some(run.join("nope")), ..opts }).unwrap_err());
    assert!(err.contains("not a training run"), "{err}");
    let _ = std::fs::remove_dir_all(&run);
}

#[test]
fn compare_builds_the_table_from_per_rollout_records() {
    let dir = std::env::temp_dir().join(format!("dtamp-compare-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // (run, agent, seed, [(n_tasks, success, steps)])
    type Records = Vec<(u32, bool, usize)>;
    let reports: [(&str, &str, u64, Records); 3] = [
        ("runs/a-s0", "DTAMP", 0, vec![(1, true, 10), (1, true, 20), (1, false, 300), (1, false, 300), (2, true, 50)]),
        (
            "runs/a-s1",
            "DTAMP",
            1,
            vec![(1, true, 30), (1, false, 300), (1, false, 300), (1, false, 300), (2, false, 300)],
        ),
        ("runs/b", "replay", 0, vec![(1, true, 5), (1, true, 7)]),
    ];
    let mut paths = vec![];
    for (i, (run, agent, seed, rs)) in reports.iter().enumerate() {
        let mut rollouts: Vec<_> =
            rs.iter().map(|&(n, s, steps)| serde_json::json!({"n_tasks": n, "success": s, "steps": steps})).collect();
        if i == 1 {
            // One of the two tasks of the failed 2-task chain held at the end: half credit.
            rollouts[4]["tasks"] = serde_json::json!(["open_drawer", "turn_on_led"]);
            rollouts[4]["completed"] = serde_json::json!(["turn_on_led"]);
        }
        let v = serde_json::json!({"agent": agent, "run": run, "seed": seed, "rollouts": rollouts});
        let p = dir.join(format!("r{i}"));
        std::fs::create_dir_all(&p).unwrap();
        std::fs::write(p.join("report.json"), v.to_string()).unwrap();
        paths.push(p);
    }
    // The same report twice (here once as its folder, once as its file) is not two seeds.
    let twice = [paths[0].clone(), paths[0].join("report.json")];
    let err = dtamp::eval::compare::compare(&twice).unwrap_err().to_string();
    assert!(err.contains("given twice"), "{err}");
    let methods = dtamp::eval::compare::compare(&paths).unwrap();
    assert_eq!(methods.len(), 2, "the two seeds of run a are one method");
    let a = &methods[0];
    assert_eq!(a.label, "DTAMP · a");
    assert_eq!(a.seeds, vec![0, 1]);
    let one = &a.cells[0];
    assert_eq!((one.n_tasks, one.rollouts, one.successes), (1, 8, 3));
    assert_eq!(one.per_seed, vec![0.5, 0.25]);
    assert!((one.mean - 0.375).abs() < 1e-12);
    assert!((one.std - (0.125f64 * 0.125 * 2.0).sqrt()).abs() < 1e-12, "sample std of 0.5 and 0.25");
    assert!((one.avg_len - (10 + 20 + 300 * 5 + 30) as f64 / 8.0).abs() < 1e-9);
    assert_eq!(a.cells[1].per_seed, vec![1.0, 0.0]);
    assert!((one.tasks_done - 0.375).abs() < 1e-12, "records without task names count their success");
    assert!((a.cells[1].tasks_done - 0.75).abs() < 1e-12, "a success (1) and a half-done chain (0.5)");
    let md = dtamp::eval::compare::markdown(&methods);
    assert!(md.contains("| DTAMP · a | 0, 1 | 37.5 ± 17.7 % (8 rollouts) | 50.0 ± 70.7 % (2 rollouts) |"), "{md}");
    assert!(md.contains("| replay · b | 0 | 100.0 % ["), "{md}");
    assert!(md.contains("| – |"), "a method without 2-task rollouts has an empty cell: {md}");
    assert!(md.contains("| DTAMP · a | 37.5 % | 75.0 % |"), "the partial-credit table: {md}");
    dtamp::eval::compare::write(&methods, &dir.join("out")).unwrap();
    assert!(dir.join("out/compare.png").exists() && dir.join("out/compare.json").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn random_actions_break_the_open_loop_replay() {
    let ds = Dataset::open(dataset()).unwrap();
    let mut cfg = tiny();
    cfg.eval.tasks = vec![1];
    cfg.eval.rollouts = Some(12);
    cfg.eval.horizons = cfg.collect.pair_max_len;
    cfg.eval.batch = 6;
    let pairs = select_pairs(&ds, &cfg.eval, None).unwrap();
    let run = |cfg: &Config| {
        let mut agent = replay_agent(&ds, &pairs).unwrap();
        let records = run_rollouts(cfg, &ds, &specs(&pairs, &cfg.eval, 0), &mut agent, false).unwrap();
        records.iter().map(|r| (r.success, r.steps)).collect::<Vec<_>>()
    };
    let clean = run(&cfg);
    cfg.sim.random_action_prob = 0.5;
    let noisy = run(&cfg);
    assert_eq!(noisy, run(&cfg), "the perturbation is deterministic per pair");
    let wins = |v: &[(bool, usize)]| v.iter().filter(|r| r.0).count();
    assert!(wins(&clean) * 100 >= 90 * clean.len(), "clean replay: {} of {}", wins(&clean), clean.len());
    assert!(
        wins(&noisy) < wins(&clean),
        "an open-loop replay must lose successes when half the actions are random: {} vs {}",
        wins(&noisy),
        wins(&clean)
    );
}
