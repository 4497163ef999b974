//! Fault injection: what a user can get wrong or break (a second writer, a killed job's lock, a resume
//! with another seed or config, a deleted index, non-finite values in the data, networks that cannot
//! read the images a config would collect) ends in a clear error before any work, or in the exact
//! result, never in a silently wrong one. Tiny configs; docs/design.md ("Faults") lists every case.

use dtamp::config::{AgentKind, Config};
use dtamp::data::store::{Dataset, read_episode};
use dtamp::play::collect::collect;
use dtamp::train::pipeline::{TrainOpts, calvin_train};
use dtamp::util::lock::LOCK_FILE;
use std::path::{Path, PathBuf};

fn tiny() -> Config {
    Config::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.toml"))).unwrap()
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dtamp-faults-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A lock as a running process holds it (this test process: alive).
fn held_lock(dir: &Path, what: &str) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join(LOCK_FILE), format!("{} {what}\n", std::process::id())).unwrap();
}

fn opts(root: &Path) -> TrainOpts {
    dtamp::nn::device::set_cpu_threads(1);
    TrainOpts {
        out: root.join("runs"),
        seed: 3,
        device: dtamp::nn::device::DeviceSpec::Cpu.device(),
        steps: None,
        resume: false,
        lmp_from: None,
        show_progress: false,
        check_dataset: None,
    }
}

#[test]
fn a_second_collector_is_refused_and_a_killed_ones_lock_is_taken_over() {
    let cfg = tiny();
    let dir = temp_dir("lock");
    held_lock(&dir, "collect");
    let err = collect(&cfg, &dir, 300, 2, 7, false, false).unwrap_err().to_string();
    assert!(err.contains(&format!("in use by process {} (collect)", std::process::id())), "{err}");
    let names: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().map(|e| e.file_name()).collect();
    assert_eq!(names, [LOCK_FILE], "nothing was written beside the holder's lock");
    // A lock whose process is gone (a kill -9) does not block the next collection.
    std::fs::write(dir.join(LOCK_FILE), "4294967295 collect\n").unwrap();
    collect(&cfg, &dir, 300, 2, 7, false, false).unwrap();
    assert!(Dataset::open(&dir).is_ok());
    assert!(!dir.join(LOCK_FILE).exists(), "released when done");
}

#[test]
fn a_resume_with_another_seed_or_config_is_refused_and_a_deleted_index_is_rebuilt_exactly() {
    let cfg = tiny();
    let dir = temp_dir("resume");
    collect(&cfg, &dir, 300, 2, 7, false, false).unwrap();
    let before = Dataset::open(&dir).unwrap().meta;
    std::fs::remove_file(dir.join("dataset.h5")).unwrap();
    let err = collect(&cfg, &dir, 300, 2, 8, true, false).unwrap_err().to_string();
    assert!(err.contains("seed = 7") && err.contains("has 8"), "{err}");
    let mut longer = cfg.clone();
    longer.collect.episode_frames = 150;
    let err = collect(&longer, &dir, 300, 2, 7, true, false).unwrap_err().to_string();
    assert!(err.contains("collect.episode_frames = 300"), "{err}");
    let mut more = cfg.clone();
    more.collect.validation_frames = 900;
    let err = collect(&more, &dir, 300, 2, 7, true, false).unwrap_err().to_string();
    assert!(err.contains("collect.validation_frames"), "{err}");
    // The same seed and config (another worker count) rebuild the very index that was deleted.
    collect(&cfg, &dir, 300, 1, 7, true, false).unwrap();
    let after = Dataset::open(&dir).unwrap().meta;
    assert_eq!(after.episodes, before.episodes);
    assert_eq!(after.window_pairs, before.window_pairs);
    assert_eq!(after.annotations, before.annotations);
}

#[test]
fn non_finite_values_in_a_dataset_are_refused_naming_file_dataset_and_frame() {
    let cfg = tiny();
    let dir = temp_dir("nan");
    collect(&cfg, &dir, 300, 2, 7, false, false).unwrap();
    let file = dir.join("episode_00000.h5");
    {
        let f = hdf5::File::open_rw(&file).unwrap();
        let d = f.dataset("robot_obs").unwrap();
        let mut v = d.read_raw::<f64>().unwrap();
        v[5 * 15 + 2] = f64::NAN;
        d.write_raw(&v).unwrap();
    }
    let err = read_episode(&dir, 0).unwrap_err().to_string();
    assert!(err.contains("episode_00000.h5") && err.contains("`robot_obs` frame 5 column 2 is NaN"), "{err}");
    let nn = dtamp::nn::config::NnConfig::tiny();
    let err = dtamp::data::batch::open_play_data(&dir, &nn, "tiny").err().unwrap().to_string();
    assert!(err.contains("robot_obs") && err.contains("frame 5"), "{err}");
    // The frame-by-frame reads of an evaluation (a pair's start and goal, the replayed actions)
    // refuse them too, the frame counted from the episode's start.
    {
        let f = hdf5::File::open_rw(&file).unwrap();
        let d = f.dataset("exec_actions").unwrap();
        let mut v = d.read_raw::<f64>().unwrap();
        v[9 * 7 + 4] = f64::INFINITY;
        d.write_raw(&v).unwrap();
    }
    let ds = Dataset::open(&dir).unwrap();
    let err = ds.low(5).err().unwrap().to_string();
    assert!(err.contains("episode_00000.h5") && err.contains("`robot_obs` frame 5 column 2 is NaN"), "{err}");
    assert!(ds.low(4).is_ok());
    let err = ds.exec_actions(8, 12).err().unwrap().to_string();
    assert!(err.contains("`exec_actions` frame 9 column 4 is inf"), "{err}");
    // An evaluation checks its pairs' episodes whole before it writes anything.
    let err = ds.check_finite([2]).unwrap_err().to_string();
    assert!(err.contains("episode_00000.h5") && err.contains("`robot_obs` frame 5 column 2 is NaN"), "{err}");
    assert!(ds.check_finite([]).is_ok());
}

#[test]
fn a_state_width_no_feature_layout_has_is_refused_naming_both() {
    let cfg = tiny();
    let dir = temp_dir("state-dim");
    collect(&cfg, &dir, 300, 2, 7, false, false).unwrap();
    let mut nn = dtamp::nn::config::NnConfig::tiny();
    nn.obs = dtamp::nn::config::ObsMode::State;
    nn.state_dim = 55;
    let err = dtamp::data::batch::open_play_data(&dir, &nn, "mine.toml").err().unwrap().to_string();
    assert!(
        err.contains("state_dim = 55") && err.contains("(mine.toml)") && err.contains("51") && err.contains("60"),
        "{err}"
    );
    for d in [51, 60] {
        nn.state_dim = d;
        assert!(dtamp::data::batch::open_play_data(&dir, &nn, "mine.toml").is_ok(), "state_dim = {d}");
    }
}

#[test]
fn a_locked_run_or_report_folder_refuses_a_second_writer_before_any_work() {
    let mut cfg = tiny();
    let root = temp_dir("run-lock");
    cfg.train.dataset = root.join("data").display().to_string();
    held_lock(&root.join("runs").join(&cfg.train.run), "calvin-train");
    let err = calvin_train(&cfg, &opts(&root)).err().unwrap().to_string();
    assert!(err.contains("in use by process") && err.contains("calvin-train"), "{err}");
    assert!(!root.join("data").exists(), "refused before collecting");

    // An evaluation into a folder another evaluation writes is refused before its rollouts.
    let data = root.join("data");
    collect(&cfg, &data, 300, 2, 7, false, false).unwrap();
    let out = root.join("report");
    held_lock(&out, "evaluate");
    let mut eo = dtamp::eval::EvalOpts::new(PathBuf::new(), 0, dtamp::nn::device::DeviceSpec::Cpu.device());
    eo.run = None;
    eo.dataset = Some(data);
    eo.out = Some(out.clone());
    eo.agent = Some(AgentKind::Random);
    let err = dtamp::eval::evaluate(&eo).err().unwrap();
    assert!(format!("{err:#}").contains("in use by process"), "{err:#}");
    assert!(!out.join("report.json").exists());
}

#[test]
fn networks_that_cannot_read_the_configured_images_are_refused_before_collecting() {
    let mut cfg = tiny();
    let root = temp_dir("size");
    cfg.train.dataset = root.join("data").display().to_string();
    cfg.collect.static_size = 32; // the tiny networks read 16 px
    let err = calvin_train(&cfg, &opts(&root)).err().unwrap().to_string();
    assert!(err.contains("collect.static_size = 32") && err.contains("image_size = 16"), "{err}");
    assert!(!root.join("data").exists());
    // A dataset path that points at some other folder is not collected into.
    let mut cfg = tiny();
    std::fs::create_dir_all(root.join("notes")).unwrap();
    std::fs::write(root.join("notes/plan.txt"), "mine").unwrap();
    cfg.train.dataset = root.join("notes").display().to_string();
    let err = calvin_train(&cfg, &opts(&root)).err().unwrap().to_string();
    assert!(err.contains("not a dataset folder") && err.contains("plan.txt"), "{err}");
    assert_eq!(std::fs::read_dir(root.join("notes")).unwrap().count(), 1, "nothing written there");
}

#[test]
fn the_tiny_config_trains_and_evaluates_from_the_command_line() {
    let cwd = temp_dir("cli");
    std::fs::create_dir_all(&cwd).unwrap();
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.toml");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dtamp"))
        .args(["calvin-train", "--config", config])
        .current_dir(&cwd)
        .output()
        .unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    assert!(cwd.join("runs/tiny/eval/report.json").exists(), "{text}");
    assert!(cwd.join("runs/tiny/skills.bin").exists(), "the labels live with the run");
    assert!(!cwd.join("runs/tiny").join(LOCK_FILE).exists());
}

#[test]
fn an_evaluation_without_pairs_in_the_dataset_is_refused_before_training() {
    let mut cfg = tiny();
    let root = temp_dir("nopairs");
    cfg.train.dataset = root.join("data").display().to_string();
    // No skill window starts with the hand 5 m from its task: the validation play has no window pair.
    cfg.collect.pair_min_dist = 5.0;
    let o = TrainOpts { check_dataset: Some(dtamp::eval::check_closing_pairs), ..opts(&root) };
    let err = format!("{:#}", calvin_train(&cfg, &o).unwrap_err());
    assert!(err.contains("checked before training") && err.contains("no pair with exactly 1 task"), "{err}");
    let run = root.join("runs").join(&cfg.train.run);
    assert!(!run.join("checkpoints").exists() && !run.join("metrics.jsonl").exists(), "no stage trained");
    // Without the check (a library caller that evaluates elsewhere) the same run trains.
    assert!(calvin_train(&cfg, &opts(&root)).is_ok());

    // Resumed under other networks (here the planner's data scale), the run is refused before any
    // stage loads, naming the table that differs; under its own nn.toml it resumes.
    let changed = root.join("nn-changed.toml");
    let text = dtamp::nn::config::TINY_TOML;
    assert!(!text.contains("latent_scale = 2.0"));
    std::fs::write(&changed, text.replace("[diffusion]", "[diffusion]\nlatent_scale = 2.0")).unwrap();
    let mut other = cfg.clone();
    other.train.nn = changed.display().to_string();
    let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let resume = TrainOpts { resume: true, ..opts(&root) };
    let err = format!("{:#}", calvin_train(&other, &resume).unwrap_err());
    assert!(err.contains("--resume with other networks") && err.contains("[diffusion]"), "{err}");
    assert_eq!(std::fs::read_to_string(run.join("metrics.jsonl")).unwrap(), metrics, "nothing written");
    assert!(calvin_train(&cfg, &resume).is_ok());
}

#[test]
fn an_evaluation_whose_rollout_the_simulator_stops_keeps_its_report_and_fails() {
    let cfg = tiny();
    let dir = temp_dir("diverge");
    collect(&cfg, &dir, 300, 2, 7, false, false).unwrap();
    // The first evaluation pair starts from a physically impossible (finite) state: every physics
    // entry of its start frame's sim_state at 1e9, so the first step diverges.
    let mut e = cfg.eval.clone();
    e.tasks = vec![1];
    e.rollouts = Some(2);
    let ds = Dataset::open(&dir).unwrap();
    let pairs = dtamp::eval::select_pairs(&ds, &e, None).unwrap();
    assert_eq!(pairs.len(), 2);
    let (k, i) = ds.locate(pairs[0].start).unwrap();
    let file = dir.join(dtamp::data::store::episode_file_name(ds.meta.episodes[k].index));
    let physics = dtamp::sim::state::SimState::physics_len_of(ds.meta.sim_state_len);
    drop(ds);
    {
        let f = hdf5::File::open_rw(&file).unwrap();
        let d = f.dataset("sim_state").unwrap();
        let len = d.shape()[1];
        let mut v = d.read_raw::<f64>().unwrap();
        v[i * len..i * len + physics].iter_mut().for_each(|x| *x = 1e9);
        d.write_raw(&v).unwrap();
    }
    let out = dir.join("report");
    let mut eo = dtamp::eval::EvalOpts::new(PathBuf::new(), 0, dtamp::nn::device::DeviceSpec::Cpu.device());
    eo.run = None;
    eo.dataset = Some(dir.clone());
    eo.out = Some(out.clone());
    eo.agent = Some(AgentKind::Random);
    eo.rollouts = Some(2);
    eo.tasks = Some(vec![1]);
    let err = format!("{:#}", dtamp::eval::evaluate(&eo).unwrap_err());
    assert!(err.contains("1 of 2 rollouts were stopped by the simulator"), "{err}");
    // The report of both rollouts was written first: the failed one counts as a failure.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["sim_errors"], 1, "{report}");
    let rollouts = report["rollouts"].as_array().unwrap();
    assert_eq!(rollouts.len(), 2);
    let failed: Vec<_> = rollouts.iter().filter(|r| !r["error"].is_null()).collect();
    assert_eq!(failed.len(), 1);
    assert_eq!(failed[0]["success"], false);
    assert_eq!(failed[0]["start"], pairs[0].start);
}

#[test]
fn an_interrupted_evaluation_resumes_from_its_journal_to_the_uninterrupted_report() {
    let mut cfg = tiny();
    let root = temp_dir("journal");
    cfg.train.dataset = root.join("data").display().to_string();
    cfg.eval.rollouts = Some(6);
    cfg.eval.gif_rollouts = 3;
    calvin_train(&cfg, &opts(&root)).unwrap();
    let run = root.join("runs").join(&cfg.train.run);
    let eval = |out: &Path| {
        let mut eo = dtamp::eval::EvalOpts::new(run.clone(), 0, dtamp::nn::device::DeviceSpec::Cpu.device());
        eo.out = Some(out.to_path_buf());
        dtamp::eval::evaluate(&eo)
    };
    let whole = eval(&root.join("whole")).unwrap();
    // A write that fails after some rollouts (rollout 2's GIF path is a folder) stops the evaluation;
    // the rollouts finished before it are in the journal.
    let out = root.join("resumed");
    std::fs::create_dir_all(out.join("rollout_2.gif")).unwrap();
    let err = format!("{:#}", eval(&out).unwrap_err());
    assert!(err.contains("rollout_2.gif"), "{err}");
    let journal = out.join(dtamp::eval::journal::JOURNAL_FILE);
    let lines = std::fs::read_to_string(&journal).unwrap().lines().count();
    assert!((2..7).contains(&lines), "a key line and some of the 6 rollouts: {lines} lines");
    assert!(!out.join("report.json").exists());
    // Started again, it runs only the rest and writes the report of the uninterrupted evaluation.
    std::fs::remove_dir(out.join("rollout_2.gif")).unwrap();
    let resumed = eval(&out).unwrap();
    assert!(!journal.exists(), "the journal goes once the report is written");
    let fields = |r: &dtamp::eval::report::Report| -> Vec<String> {
        r.rollouts
            .iter()
            .map(|x| format!("{} {} {} {:?} {:?}", x.start, x.success, x.steps, x.completed, x.switches))
            .collect()
    };
    assert_eq!(fields(&resumed), fields(&whole));
    assert!(out.join("rollout_2.gif").is_file());
    // A journal of another evaluation in the folder is refused, its records kept.
    std::fs::write(&journal, "{\"label\":\"something else\"}\n").unwrap();
    let err = format!("{:#}", eval(&out).unwrap_err());
    assert!(err.contains("holds the rollouts of another evaluation"), "{err}");
    assert_eq!(std::fs::read_to_string(&journal).unwrap(), "{\"label\":\"something else\"}\n");

    // The planner probe into a folder another process writes is refused before its updates.
    let probe_out = root.join("probe");
    held_lock(&probe_out, "probe-planner");
    let err = dtamp::train::probe::probe_planner(&dtamp::train::probe::ProbeOpts {
        steps: 100_000,
        sequences: 4,
        ..dtamp::train::probe::ProbeOpts::new(dtamp::run::ProbeTarget {
            run: run.clone(),
            dataset: None,
            out: Some(probe_out.clone()),
        })
    })
    .unwrap_err();
    assert!(format!("{err:#}").contains("in use by process"), "{err:#}");
    assert!(!probe_out.join("report.md").exists());
}
