//! The training pipeline end to end on the tiny configuration.

use dtamp::config::Config;
use dtamp::train::pipeline::{TrainOpts, calvin_train};
use std::path::{Path, PathBuf};

fn tiny(name: &str) -> (Config, PathBuf) {
    let mut cfg = Config::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.toml"))).unwrap();
    let root = std::env::temp_dir().join(format!("dtamp-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    cfg.collect.static_size = 16;
    cfg.collect.gripper_size = 16;
    cfg.train.dataset = root.join("data").display().to_string();
    (cfg, root)
}

/// libtorch's random generator is global to the process: tests that train hold this lock so that
/// one's draws cannot interleave with another's (exact resume depends on it).
static TRAINING: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn training() -> std::sync::MutexGuard<'static, ()> {
    TRAINING.lock().unwrap_or_else(|e| e.into_inner())
}

/// What the command layer does after training: the run's own evaluation into `<run>/eval`.
fn evaluate_run(s: &dtamp::train::pipeline::TrainSummary, seed: u64) -> dtamp::eval::report::Report {
    let eo = dtamp::eval::EvalOpts {
        dataset: Some(s.data_dir.clone()),
        out: Some(s.run_dir.join("eval")),
        ..dtamp::eval::EvalOpts::new(s.run_dir.clone(), seed, dtamp::nn::device::DeviceSpec::Cpu.device())
    };
    dtamp::eval::evaluate(&eo).unwrap()
}

fn opts(root: &Path, steps: Option<usize>, resume: bool) -> TrainOpts {
    dtamp::nn::device::set_cpu_threads(1);
    TrainOpts {
        out: root.join("runs"),
        seed: 3,
        device: dtamp::nn::device::DeviceSpec::Cpu.device(),
        steps,
        resume,
        lmp_from: None,
        show_progress: false,
        check_dataset: None,
    }
}

#[test]
fn the_pipeline_runs_end_to_end_and_resumes_exactly() {
    let _guard = training();
    let (cfg, root) = tiny("e2e");
    let s = calvin_train(&cfg, &opts(&root, None, false)).unwrap();
    let run = &s.run_dir;
    for f in ["config.toml", "metrics.jsonl", "loss_lmp.png", "loss_dtamp.png", "reconstructions.png", "timing.json"] {
        assert!(run.join(f).exists(), "{f} written");
    }
    assert!(Path::new(&cfg.train.dataset).join("dataset.h5").exists(), "the missing dataset was collected");
    assert!(s.lmp_first_last.unwrap().0.is_finite() && s.dtamp_first_last.unwrap().1.is_finite());
    let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    assert!(metrics.lines().any(|l| l.contains("\"stage\":\"dtamp\"") && l.contains("decoder")));
    // The planner-only stage ran on the frozen codes after DTAMP and checkpointed its U-Net.
    let (p0, p1) = s.planner_first_last.expect("train.planner_steps > 0 in the tiny config");
    assert!(p0.is_finite() && p1.is_finite());
    let planner_steps = cfg.train.planner_steps;
    assert!(run.join(format!("checkpoints/planner/step_{planner_steps:08}/model.bpk")).exists());
    assert!(metrics.lines().any(|l| l.contains("\"stage\":\"planner\"")));
    assert!(std::fs::read_to_string(run.join("timing.json")).unwrap().contains("planner_s"));

    // Training does not evaluate; the command layer does, as here (`<run>/eval`). The report's
    // numbers match its per-rollout records.
    assert!(!run.join("eval").exists(), "training alone writes no evaluation");
    evaluate_run(&s, 3);
    let eval = run.join("eval");
    for f in ["report.md", "report.json", "success.png", "rollout_0.gif"] {
        assert!(eval.join(f).exists(), "eval/{f} written");
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(eval.join("report.json")).unwrap()).unwrap();
    let rollouts = report["rollouts"].as_array().unwrap();
    assert!(!rollouts.is_empty() && rollouts.len() <= cfg.eval.rollouts.unwrap());
    let by = &report["by_tasks"][0];
    let wins = rollouts.iter().filter(|r| r["success"].as_bool().unwrap()).count();
    assert_eq!(by["successes"].as_u64().unwrap() as usize, wins);
    assert_eq!(by["rollouts"].as_u64().unwrap() as usize, rollouts.len());
    let mean_len = rollouts.iter().map(|r| r["steps"].as_f64().unwrap()).sum::<f64>() / rollouts.len() as f64;
    assert!((by["avg_len"].as_f64().unwrap() - mean_len).abs() < 1e-9);
    for r in rollouts {
        let steps = r["steps"].as_u64().unwrap();
        assert!(steps >= 1 && steps <= cfg.eval.horizons[0] as u64);
        assert!(r["plans"].as_u64().unwrap() >= 1, "DTAMP plans at least once per rollout");
    }
    let md = std::fs::read_to_string(eval.join("report.md")).unwrap();
    assert!(md.contains(&format!("| 1 | {} |", rollouts.len())), "{md}");
    assert!(md.contains("Table 3") && md.contains("different environment"));

    // Milestone strips decode the plan of a pair.
    let dump = dtamp::eval::DumpOpts {
        run: run.clone(),
        out: None,
        dataset: Some(PathBuf::from(&cfg.train.dataset)),
        pairs: 1,
        tasks: 1,
        seed: 0,
        device: dtamp::nn::device::DeviceSpec::Cpu.device(),
        show_progress: false,
    };
    let strips = dtamp::eval::dump_milestones(&dump).unwrap();
    assert_eq!(strips.len(), 1);
    let img = image::open(&strips[0]).unwrap();
    let tile = 2 * cfg.collect.static_size + 6;
    let h = dtamp::nn::config::NnConfig::tiny().diffusion.horizon;
    assert!(img.width() >= (tile * (h as u32 + 1)), "start, H−1 milestones and the goal in the top row");

    // Planner ablations get their own label and report folder.
    let ablation = dtamp::eval::EvalOpts {
        rollouts: Some(1),
        workers: Some(1),
        planner: dtamp::eval::PlannerOverrides {
            sampler: Some(dtamp::config::EvalSampler::Ddpm),
            delta_target: Some(0.1),
            ..Default::default()
        },
        ..dtamp::eval::EvalOpts::new(run.clone(), 0, dtamp::nn::device::DeviceSpec::Cpu.device())
    };
    let r = dtamp::eval::evaluate(&ablation).unwrap();
    let n = dtamp::nn::config::NnConfig::tiny().diffusion.steps;
    assert_eq!(r.agent, format!("DTAMP [DDPM-{n}, guidance Δ_target 0.1]"));
    assert!(run.join(format!("eval-ddpm-{n}-guidance-target-0.1/report.json")).exists());
    // `--record-plans` writes each rollout's sampled plan: H rows, row 0 the start.
    let recorded =
        dtamp::eval::EvalOpts { record_plans: true, out: Some(run.join("eval-recorded-plans")), ..ablation.clone() };
    let n_rollouts = dtamp::eval::evaluate(&recorded).unwrap().rollouts.len();
    let log = std::fs::read_to_string(run.join("eval-recorded-plans/plans.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = log.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert!(n_rollouts > 0);
    assert_eq!(lines.len(), n_rollouts, "one line per rollout: {log}");
    let rows = lines[0]["rows"].as_array().unwrap();
    assert_eq!(rows.len(), h, "the start and the H − 1 planned rows");
    assert!(rows.iter().all(|r| r.as_array().unwrap().len() == rows[0].as_array().unwrap().len()));
    // So does the robustness experiment's noise level.
    let noisy = dtamp::eval::EvalOpts { planner: Default::default(), random_action_prob: Some(0.5), ..ablation };
    let r = dtamp::eval::evaluate(&noisy).unwrap();
    assert_eq!(r.agent, "DTAMP [random actions p = 0.5]");
    assert!(run.join("eval-p0.5/report.json").exists());
    // And so do the milestone-following thresholds δ and τ_lim.
    let thresholds = dtamp::eval::EvalOpts {
        planner: dtamp::eval::PlannerOverrides { delta: Some(0.5), tau_lim: Some(8), ..Default::default() },
        random_action_prob: None,
        ..noisy
    };
    let r = dtamp::eval::evaluate(&thresholds).unwrap();
    assert_eq!(r.agent, "DTAMP [δ 0.5, τ_lim 8]");
    assert!(run.join("eval-d-0.5-tlim-8/report.json").exists());
    // And the skill decoder's action rule, for DTAMP and for the Play-LMP baseline.
    let sampled = dtamp::eval::EvalOpts {
        planner: dtamp::eval::PlannerOverrides {
            skill_action: Some(dtamp::nn::models::lmp::SkillAction::Sample),
            ..Default::default()
        },
        ..thresholds
    };
    let r = dtamp::eval::evaluate(&sampled).unwrap();
    assert_eq!(r.agent, "DTAMP [skill action sample]");
    assert!(run.join("eval-skill-action-sample/report.json").exists());
    let lmp = dtamp::eval::EvalOpts { agent: Some(dtamp::config::AgentKind::PlayLmp), ..sampled };
    assert_eq!(dtamp::eval::evaluate(&lmp).unwrap().agent, "Play-LMP [skill action sample]");
    assert!(run.join("eval-play_lmp-skill-action-sample/report.json").exists());
    // The diagnostics: recorded skills through the decoder, recorded milestones through the actor.
    let diag = |agent| dtamp::eval::EvalOpts { agent: Some(agent), planner: Default::default(), ..lmp.clone() };
    let r = dtamp::eval::evaluate(&diag(dtamp::config::AgentKind::SkillReplay)).unwrap();
    assert_eq!(r.agent, "skill replay (recorded skills, closed loop)");
    for x in &r.rollouts {
        let (start, end) = (x.start, x.end);
        assert_eq!(x.plans, (end - start).div_ceil(cfg.eval.skill_duration), "one recorded skill per 16 frames");
    }
    let r = dtamp::eval::evaluate(&diag(dtamp::config::AgentKind::DtampRecorded)).unwrap();
    assert_eq!(r.agent, "DTAMP with recorded milestones");
    assert!(r.rollouts.iter().all(|x| x.plans == 1) && run.join("eval-dtamp_recorded/report.json").exists());
    // The run's own evaluation used the windows protocol; the reference protocol is one flag away,
    // with its own label and folder.
    assert_eq!(report["eval"]["protocol"], "windows");
    assert_eq!(report["obs"], "rgb");
    let reference = dtamp::eval::EvalOpts {
        protocol: Some(dtamp::config::Protocol::Reference),
        ..dtamp::eval::EvalOpts::new(run.clone(), 0, dtamp::nn::device::DeviceSpec::Cpu.device())
    };
    let r = dtamp::eval::evaluate(&reference).unwrap();
    assert_eq!(r.eval.protocol, dtamp::config::Protocol::Reference);
    assert_eq!(r.agent, "DTAMP [reference protocol]");
    assert!(run.join("eval-reference-protocol/report.json").exists());

    // Agents key what they recorded by the pair, not by its start frame: pairs that share a start
    // frame get their own recorded skills and milestones.
    {
        use dtamp::data::store::{Dataset, Pair};
        let dev = dtamp::nn::device::DeviceSpec::Cpu.device();
        let ds = Dataset::open(Path::new(&cfg.train.dataset)).unwrap();
        let long = *ds.meta.pairs.iter().find(|p| p.end - p.start > 40).expect("a pair longer than 40 frames");
        let short = Pair { end: long.start + 12, ..long };
        let pairs = [long, short, long];
        let mut c = cfg.clone();
        c.eval.horizons = [8, 8, 8];
        c.eval.batch = 3;
        let specs = dtamp::eval::specs(&pairs, &c.eval, 0);
        let d = c.eval.skill_duration;
        let (_, lmp) = dtamp::run::load_lmp(run, &dev).unwrap();
        let mut agent = dtamp::agent::skill_replay::SkillReplayAgent::new(
            lmp,
            &ds,
            &pairs,
            d,
            dtamp::nn::models::lmp::SkillAction::Mean,
            0,
            "skill replay",
        )
        .unwrap();
        let recs = dtamp::eval::rollout::run_rollouts(&c, &ds, &specs, &mut agent, false).unwrap();
        let skills: Vec<usize> = recs.iter().map(|r| r.plans).collect();
        let n_long = (long.end - long.start).div_ceil(d);
        assert_eq!(skills, vec![n_long, 1, n_long], "each rollout replays its own pair's skills");
        let (_, policy) = dtamp::run::load_policy(run, &dev).unwrap();
        let recorded = dtamp::agent::factory::recorded_milestones(&ds, &pairs, policy.nn.obs, d).unwrap();
        c.eval.agent = dtamp::config::AgentKind::DtampRecorded;
        let mut agent = dtamp::agent::factory::dtamp_agent(policy, &c.eval, 0, "recorded").with_recorded(recorded);
        let recs = dtamp::eval::rollout::run_rollouts(&c, &ds, &specs, &mut agent, false).unwrap();
        let plan: Vec<usize> = recs.iter().map(|r| r.plan.len()).collect();
        let m_long = (long.start + d..long.end).step_by(d).count() + 1;
        assert_eq!(plan, vec![m_long, 1, m_long], "each rollout follows its own pair's milestones (+ the goal)");
    }

    // An interrupted run (stopped after 10 DTAMP updates) resumed to 16 equals the uninterrupted one.
    let (mut cfg2, root2) = tiny("resume");
    cfg2.train.dataset = cfg.train.dataset.clone();
    calvin_train(&cfg2, &opts(&root2, Some(10), false)).unwrap();
    // Damage the newest checkpoint: resume must fall back to the previous one.
    let ck = root2.join("runs/tiny/checkpoints/dtamp/step_00000010/model.bpk");
    let len = std::fs::metadata(&ck).unwrap().len();
    std::fs::write(&ck, vec![0u8; len as usize / 2]).unwrap();
    // Resuming under another seed than the run's (its run.json) is refused.
    let err = format!("{:#}", calvin_train(&cfg2, &TrainOpts { seed: 4, ..opts(&root2, Some(16), true) }).unwrap_err());
    assert!(err.contains("run.json") && err.contains("--seed 3"), "{err}");
    let s2 = calvin_train(&cfg2, &opts(&root2, Some(16), true)).unwrap();
    // Compare the weights through the networks' outputs (burnpack files also hold random parameter
    // ids, so their bytes differ).
    let out = |path: PathBuf| {
        use burn::module::Module;
        use burn::prelude::*;
        let nn = dtamp::nn::config::NnConfig::tiny();
        let dev = dtamp::nn::device::DeviceSpec::Cpu.device();
        let m = dtamp::nn::dtamp::Dtamp::new(&nn, &dev).load_file(path);
        let s = nn.image_size;
        let x: Vec<f32> = (0..2 * 3 * s * s).map(|i| ((i % 17) as f32 / 8.5) - 1.0).collect();
        let obs = dtamp::nn::models::perception::Obs::Rgb(Tensor::from_data(TensorData::new(x, [1, 2, 3, s, s]), &dev));
        m.encode(&obs).try_into_vec_as::<f32>().unwrap()
    };
    let a = out(run.join("checkpoints/dtamp/step_00000016/model.bpk"));
    let b = out(s2.run_dir.join("checkpoints/dtamp/step_00000016/model.bpk"));
    assert_eq!(a, b, "resumed weights are identical to the uninterrupted run's");
    // Losses at the logged steps agree exactly too (not the rows' times and waits), and the resumed
    // run logged each step once: the interrupted segment's rows after its update-5 checkpoint went.
    let rows = |p: &Path| {
        let text = std::fs::read_to_string(p.join("metrics.jsonl")).unwrap();
        text.lines()
            .map(|l| {
                let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
                let m = v.as_object_mut().unwrap();
                assert!(m.remove(dtamp::train::metrics::TIME_KEY).is_some(), "every row has its time: {l}");
                m.remove("wait_fraction");
                v
            })
            .collect::<Vec<_>>()
    };
    let (ra, rb) = (rows(run), rows(&s2.run_dir));
    let steps_of =
        |r: &[serde_json::Value]| r.iter().map(|v| (v["stage"].clone(), v["step"].clone())).collect::<Vec<_>>();
    assert_eq!(steps_of(&ra), steps_of(&rb), "the same logged steps, once each");
    let dtamp_16 =
        |r: &[serde_json::Value]| r.iter().find(|v| v["stage"] == "dtamp" && v["step"] == 16).unwrap().clone();
    assert_eq!(dtamp_16(&ra), dtamp_16(&rb));
    // The planner stage of the interrupted run (on the step-10 encoders) was discarded and re-run on
    // the resumed encoders: its losses equal the uninterrupted run's.
    let planner_last = |r: &[serde_json::Value]| {
        r.iter().find(|v| v["stage"] == "planner" && v["step"] == planner_steps as u64).unwrap().clone()
    };
    assert_eq!(planner_last(&ra), planner_last(&rb));
    // Resuming the finished run trains nothing and loses nothing: the losses its summary names come
    // from the rows and the stage times go on from timing.json (three segments now).
    // (Equal up to serde_json's float parsing, which may be one ulp off the written f64.)
    let s3 = calvin_train(&cfg2, &opts(&root2, Some(16), true)).unwrap();
    for (a, b) in [s3.lmp_first_last, s3.dtamp_first_last, s3.planner_first_last].into_iter().zip([
        s2.lmp_first_last,
        s2.dtamp_first_last,
        s2.planner_first_last,
    ]) {
        let ((a0, a1), (b0, b1)) = (a.unwrap(), b.unwrap());
        assert!((a0 - b0).abs() <= 1e-12 * b0.abs() && (a1 - b1).abs() <= 1e-12 * b1.abs(), "{a:?} against {b:?}");
    }
    assert!(s3.dtamp_first_last.unwrap().0.is_finite());
    // Data loading ran again (added); labels were reused; the trained stages keep their rows' times
    // (the last row is written just before the stage's last checkpoint); training alone spends no
    // evaluation time.
    use dtamp::train::timing::Part;
    let (a, b) = (Part::ALL.map(|p| s2.timing.seconds(p)), Part::ALL.map(|p| s3.timing.seconds(p)));
    assert!(b[0] > a[0] && b[5] == 0.0 && b[2] >= a[2] && a[2] > 0.0, "{a:?} then {b:?}");
    assert!([1, 3, 4].iter().all(|&i| b[i] >= 0.5 * a[i] && b[i] > 0.0), "{a:?} then {b:?}");
    let timing = std::fs::read_to_string(s3.run_dir.join("timing.json")).unwrap();
    assert!(timing.contains("\"segments\": 3"), "{timing}");
    // Starting afresh (no --resume) in that trained run's folder is refused and touches nothing.
    let before = std::fs::read(s2.run_dir.join("metrics.jsonl")).unwrap();
    let mut other = cfg2.clone();
    other.train.method = dtamp::config::Method::DtampNoLmp;
    let err = calvin_train(&other, &opts(&root2, Some(4), false)).unwrap_err().to_string();
    assert!(
        err.contains("already holds a trained run") && err.contains("--resume") && err.contains("planner"),
        "{err}"
    );
    assert_eq!(std::fs::read(s2.run_dir.join("metrics.jsonl")).unwrap(), before, "metrics untouched");
    assert!(s2.run_dir.join(format!("checkpoints/planner/step_{planner_steps:08}/model.bpk")).exists());
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_dir_all(&root2);
}

#[test]
fn skill_labels_equal_the_recognition_posterior_mean_of_each_window() {
    let _guard = training();
    use burn::prelude::*;
    use dtamp::data::batch::sampler_config;
    use dtamp::data::sampler::{PlayData, STATE_DIM, Sampler};
    use dtamp::nn::models::lmp::Lmp;
    use dtamp::nn::models::perception::Obs;
    use dtamp::train::pipeline::label_skills;
    use std::sync::Arc;
    let mut nn = dtamp::nn::config::NnConfig::tiny();
    nn.lmp.window = 10; // lengths 8..=10, so windows of 8 and 9 frames are padded
    let s = nn.image_size;
    let mut d = PlayData { size: s, images: vec![], rel_actions: vec![], states: vec![], episodes: vec![] };
    let mut x = 12345u32;
    let mut next = || {
        x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        x >> 8
    };
    // The first episode is long enough for H − 1 = 7 intervals of Δ = 10 (`dtamp.skill_interval`).
    let first = 80;
    for len in [first, 45usize] {
        d.episodes.push((d.frames(), len));
        for _ in 0..len {
            d.images.extend((0..s * s * 3).map(|_| (next() % 256) as u8));
            let mut a = [0f32; 7];
            for v in a.iter_mut().take(6) {
                *v = (next() % 2001) as f32 / 1000.0 - 1.0;
            }
            a[6] = if next().is_multiple_of(2) { 1.0 } else { -1.0 };
            d.rel_actions.push(a);
            d.states.push([0.0; STATE_DIM]);
        }
    }
    let data = Arc::new(d);
    let dev = dtamp::nn::device::DeviceSpec::Cpu.device();
    let lmp = Lmp::new(&nn, &dev);
    let root = std::env::temp_dir();
    let table = label_skills(&lmp, &nn, &data, 7, &opts(&root, None, false)).unwrap();
    let sampler = Sampler::new(Arc::clone(&data), sampler_config(&nn, 4), 0).unwrap();
    let (lo, hi) = (8.min(nn.lmp.window), nn.lmp.window);
    let windows = [(0, lo), (3, hi), (first + 20, (lo + hi) / 2), (first + 45 - hi - 1, hi)];
    let (obs, acts) = sampler.lmp_windows(&windows);
    let obs = Obs::Rgb(Tensor::from_data(TensorData::new(obs, [4, hi, 3, s, s]), &dev));
    let z = lmp.skill_mean(&obs, Tensor::from_data(TensorData::new(acts, [4, hi, 7]), &dev));
    let z: Vec<f32> = z.try_into_vec_as::<f32>().unwrap();
    let dim = nn.lmp.skill_dim;
    for (k, &(f, l)) in windows.iter().enumerate() {
        let got = table.get(f, l);
        assert!(got.iter().any(|v| *v != 0.0), "window {f}+{l} was labelled");
        for (a, b) in got.iter().zip(&z[k * dim..(k + 1) * dim]) {
            assert!((a - b).abs() < 1e-5, "window ({f}, {l}): label {a} vs skill_mean {b}");
        }
    }
    // `dtamp.skill_interval`: Δ is always the skill length, so only windows of that length are
    // labelled (a ninth of the work), with the same labels, and the sampler asks for nothing else.
    nn.dtamp.skill_interval = true;
    let only = label_skills(&lmp, &nn, &data, 7, &opts(&root, None, false)).unwrap();
    assert_eq!((only.min_len, only.max_len), (hi, hi));
    assert_eq!(only.z.len() * (hi - lo + 1), table.z.len());
    assert_eq!(only.get(3, hi), table.get(3, hi));
    let mut sampler = Sampler::new(Arc::clone(&data), sampler_config(&nn, 4), 0).unwrap();
    let (_, deltas) = sampler.next_sequences();
    assert!(deltas.iter().all(|&d| d == hi.min(nn.diffusion.delta_max)), "{deltas:?}");
}

#[test]
fn the_warm_up_can_be_a_share_of_the_stage() {
    let mut nn = dtamp::nn::config::NnConfig::state();
    assert_eq!(nn.dtamp.warmup_share, Some(0.25), "the state variant's Q term trains after a quarter of the stage");
    assert_eq!(nn.dtamp.warmup(4000), 1000);
    nn.dtamp.warmup_share = None;
    assert_eq!(nn.dtamp.warmup(6000), nn.dtamp.warmup_updates, "absent: the configured count");
    assert!(nn.dtamp.warmup_updates > 6000, "the reference's 50 000 outlasts a CPU stage: the Q term never trains");
    nn.dtamp.warmup_share = Some(0.05);
    assert_eq!(nn.dtamp.warmup(6000), 300);
    assert_eq!(nn.dtamp.warmup(1_000_000), 50_000, "the reference's ratio");
    nn.dtamp.warmup_share = Some(1.5);
    assert!(nn.validate().unwrap_err().to_string().contains("warmup_share"));
}

#[test]
fn the_state_variant_trains_and_evaluates_end_to_end() {
    let _guard = training();
    let (mut cfg, root) = tiny("state");
    std::fs::create_dir_all(&root).unwrap();
    let nn = dtamp::nn::config::TINY_TOML.replacen("obs = \"rgb\"", "obs = \"state\"", 1);
    assert_ne!(nn, dtamp::nn::config::TINY_TOML, "the tiny config names its observation mode");
    let nn_path = root.join("state-nn.toml");
    std::fs::write(&nn_path, nn).unwrap();
    cfg.train.nn = nn_path.display().to_string();
    cfg.train.run = "state".into();
    cfg.train.planner_ema = 0.9;
    let s = calvin_train(&cfg, &opts(&root, None, false)).unwrap();
    assert!(s.dtamp_first_last.unwrap().1.is_finite());
    // The planner's moving average is saved beside its weights (the evaluation below plans with it).
    let last = cfg.train.planner_steps;
    assert!(s.run_dir.join(format!("checkpoints/planner/step_{last:08}/ema.bpk")).exists(), "the planner's average");
    let norm = std::fs::read_to_string(s.run_dir.join("state_normalizer.json")).unwrap();
    assert!(norm.contains("min") && norm.contains("max"), "the run keeps its state normaliser");
    assert!(!s.run_dir.join("reconstructions.png").exists(), "no decoder in state mode");
    evaluate_run(&s, 3);
    assert!(s.run_dir.join("eval/report.json").exists());
    // The skill probe: one skill decoded teacher-forced and in closed loop on recorded windows of
    // both splits; re-executing the recorded commands lands where the recording did.
    let sp = dtamp::eval::skill_probe::probe_skills(
        &dtamp::eval::skill_probe::SkillProbeOpts {
            target: dtamp::run::ProbeTarget { run: s.run_dir.clone(), dataset: None, out: None },
            windows: 4,
            skill_action: None,
        },
        &dtamp::nn::device::DeviceSpec::Cpu.device(),
    )
    .unwrap();
    assert_eq!(sp.splits.iter().map(|p| p.split.as_str()).collect::<Vec<_>>(), ["training", "validation"]);
    for p in &sp.splits {
        assert_eq!(p.windows, 4);
        assert!(p.replay_cm < 0.05, "recorded commands replay to the recorded TCP: {} cm", p.replay_cm);
        assert!(p.zero_mse > 0.0 && p.teacher_mse.is_finite() && p.closed_cm.is_finite(), "{p:?}");
    }
    assert!(s.run_dir.join("probe-skills/skill_probe.md").exists());
    // The planner probe measures the run's planner on validation sequences, then trains it further
    // on the frozen codes: its held-out diffusion loss falls.
    let probe = dtamp::train::probe::probe_planner(&dtamp::train::probe::ProbeOpts {
        steps: 150,
        lr: Some(1e-3),
        batch: Some(8),
        ema: Some(0.9),
        sequences: 8,
        ..dtamp::train::probe::ProbeOpts::new(dtamp::run::ProbeTarget {
            run: s.run_dir.clone(),
            dataset: None,
            out: None,
        })
    })
    .unwrap();
    let after = probe.after.clone().unwrap();
    assert!(
        after.diffusion_loss < probe.before.diffusion_loss,
        "planner loss {} → {}",
        probe.before.diffusion_loss,
        after.diffusion_loss
    );
    let avg = probe.after_ema.clone().expect("--ema measures the moving average");
    assert!(avg.diffusion_loss.is_finite() && avg.diffusion_loss != after.diffusion_loss, "{avg:?}");
    for st in [&probe.before, &after, &avg, &probe.straight_line] {
        assert!((0.0..=8.0).contains(&st.aligned) && st.nearest <= st.aligned + 1e-9, "{st:?}");
    }
    assert!(probe.spacing > 0.0 && probe.spacing <= 8.0);
    assert_eq!(probe.losses.last().map(|l| l.0), Some(150));
    assert!(s.run_dir.join("probe-planner/report.md").exists() && s.run_dir.join("probe-planner/loss.png").exists());
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_state_space_planner_trains_and_evaluates_end_to_end() {
    let _guard = training();
    let (mut cfg, root) = tiny("state-space");
    std::fs::create_dir_all(&root).unwrap();
    let nn = dtamp::nn::config::TINY_TOML.replacen("obs = \"rgb\"", "obs = \"state\"", 1).replacen(
        "[diffusion]",
        "[diffusion]\nspace = \"state\"",
        1,
    );
    let nn_path = root.join("state-space-nn.toml");
    std::fs::write(&nn_path, nn).unwrap();
    cfg.train.nn = nn_path.display().to_string();
    cfg.train.run = "state-space".into();
    let s = calvin_train(&cfg, &opts(&root, None, false)).unwrap();
    let saved = std::fs::read_to_string(s.run_dir.join("nn.toml")).unwrap();
    assert!(saved.contains("space = \"state\""), "the run records where its planner plans");
    let (first, last) = s.planner_first_last.expect("the planner-only stage ran");
    assert!(first.is_finite() && last.is_finite());
    let r = evaluate_run(&s, 3);
    assert!(!r.rollouts.is_empty() && r.rollouts.iter().all(|x| x.plans == 1), "every rollout planned once");
    assert!(r.plans_per_rollout == 1.0 && r.plan_ms > 0.0);
    // Best of 2 plans ranked by the training states' support, re-planned on timeouts: the switches
    // reach the agent (its label and the report's [eval] say so) and every rollout finishes.
    let eo = dtamp::eval::EvalOpts {
        dataset: Some(s.data_dir.clone()),
        out: Some(s.run_dir.join("eval-variant")),
        agent: Some(dtamp::config::AgentKind::DtampReplan),
        planner: dtamp::eval::PlannerOverrides {
            plan_candidates: Some(2),
            plan_score: Some(dtamp::nn::config::CandidateScore::Support),
            replan_on: Some(dtamp::config::ReplanOn::Timeout),
            ..Default::default()
        },
        ..dtamp::eval::EvalOpts::new(s.run_dir.clone(), 3, dtamp::nn::device::DeviceSpec::Cpu.device())
    };
    let v = dtamp::eval::evaluate(&eo).unwrap();
    for part in ["best of 2 plans", "ranked by support", "re-plans on timeout"] {
        assert!(v.agent.contains(part), "label {:?} lacks {part:?}", v.agent);
    }
    assert_eq!((v.eval.plan_candidates, v.eval.replan_on), (Some(2), dtamp::config::ReplanOn::Timeout));
    assert_eq!(v.rollouts.len(), r.rollouts.len());
    assert!(v.rollouts.iter().all(|x| x.error.is_none() && x.plans >= 1));
    // The planner probe compares plans with recorded codes: a state-space run is refused by name.
    let err = dtamp::train::probe::probe_planner(&dtamp::train::probe::ProbeOpts {
        steps: 0,
        sequences: 4,
        ..dtamp::train::probe::ProbeOpts::new(dtamp::run::ProbeTarget {
            run: s.run_dir.clone(),
            dataset: None,
            out: None,
        })
    })
    .unwrap_err()
    .to_string();
    assert!(err.contains("diffusion.space"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn every_method_trains_and_evaluates_end_to_end() {
    use dtamp::config::Method;
    let _guard = training();
    let (mut cfg, root) = tiny("methods");
    cfg.train.lmp_steps = 6;
    cfg.train.dtamp_steps = 8;
    cfg.eval.rollouts = Some(2);
    let expect = [
        (Method::DtampNoLmp, "DTAMP−LMP"),
        (Method::DtampNoRecon, "DTAMP−Recon"),
        (Method::DtampNoGcil, "DTAMP−GCIL"),
        (Method::Gcbc, "GCBC"),
        (Method::PlayLmp, "Play-LMP"),
    ];
    let mut reports = Vec::new();
    for (method, agent) in expect {
        cfg.train.method = method;
        cfg.train.run = method.name().into();
        // DTAMP−GCIL borrows the LMP stage of the DTAMP−Recon run (`--lmp-from`): same seed and networks.
        let borrow = (method == Method::DtampNoGcil).then(|| root.join("runs/dtamp_no_recon"));
        let s = calvin_train(&cfg, &TrainOpts { lmp_from: borrow.clone(), ..opts(&root, None, false) }).unwrap();
        let run = &s.run_dir;
        if let Some(src) = &borrow {
            let ckpt = format!("checkpoints/lmp/step_{:08}/model.bpk", cfg.train.lmp_steps);
            let bytes = |p: &Path| std::fs::read(p).unwrap();
            assert_eq!(bytes(&run.join(&ckpt)), bytes(&src.join(&ckpt)), "the borrowed LMP is the source's");
            assert_eq!(bytes(&run.join("skills.bin")), bytes(&src.join("skills.bin")), "the labels come along");
            let record = std::fs::read_to_string(run.join("run.json")).unwrap();
            assert!(record.contains("dtamp_no_recon") && record.contains("\"seed\": 3"), "{record}");
            let lmp_rows = |p: &Path| {
                let m = std::fs::read_to_string(p.join("metrics.jsonl")).unwrap();
                m.lines().filter(|l| l.contains("\"stage\":\"lmp\"")).map(String::from).collect::<Vec<_>>()
            };
            assert_eq!(lmp_rows(run), lmp_rows(src), "the LMP loss rows come along");
            // Refused: another seed, or other LMP updates, than the source trained with.
            for (i, (what, seed, lmp_steps)) in
                [("seed", 4, cfg.train.lmp_steps), ("train.lmp_steps", 3, 7)].into_iter().enumerate()
            {
                let mut c = cfg.clone();
                c.train.lmp_steps = lmp_steps;
                c.train.run = format!("refused-{i}");
                let o = TrainOpts { lmp_from: borrow.clone(), seed, ..opts(&root, None, false) };
                let err = format!("{:#}", calvin_train(&c, &o).unwrap_err());
                assert!(err.contains(what) && err.contains("dtamp_no_recon"), "{err}");
            }
        }
        assert_eq!(s.lmp_first_last.is_some(), method.uses_lmp(), "{agent}: the LMP stage");
        assert_eq!(s.dtamp_first_last.is_some(), method.trains_dtamp(), "{agent}: the DTAMP stage");
        assert_eq!(run.join("checkpoints/lmp").exists(), method.uses_lmp(), "{agent}");
        assert_eq!(run.join("checkpoints/dtamp").exists(), method.trains_dtamp(), "{agent}");
        let decoder_trained = matches!(method, Method::DtampNoLmp | Method::DtampNoGcil);
        assert_eq!(run.join("reconstructions.png").exists(), decoder_trained, "{agent}: reconstructions");
        let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
        if method == Method::Gcbc {
            assert!(metrics.contains("\"stage\":\"gcbc\"") && !metrics.contains("critic"), "GCBC trains BC only");
        }
        evaluate_run(&s, 3);
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("eval/report.json")).unwrap()).unwrap();
        assert_eq!(report["agent"].as_str().unwrap(), agent);
        let rollouts = report["rollouts"].as_array().unwrap();
        assert_eq!(rollouts.len(), 2, "{agent}");
        let plans = rollouts[0]["plans"].as_u64().unwrap();
        match method {
            // GCBC never plans; Play-LMP draws a skill from its prior every 16 steps.
            Method::Gcbc => assert_eq!(plans, 0),
            Method::PlayLmp => {
                assert!(plans >= 1 && plans as usize <= rollouts[0]["steps"].as_u64().unwrap() as usize / 16 + 1)
            }
            _ => assert!(plans >= 1),
        }
        reports.push(run.clone());
    }
    // A Play-LMP run cannot be evaluated as DTAMP, and a DTAMP−LMP run has no Play-LMP model.
    let eo = |run: &Path, agent| dtamp::eval::EvalOpts {
        rollouts: Some(1),
        agent: Some(agent),
        workers: Some(1),
        ..dtamp::eval::EvalOpts::new(run.to_path_buf(), 0, dtamp::nn::device::DeviceSpec::Cpu.device())
    };
    let err = format!("{:#}", dtamp::eval::evaluate(&eo(&reports[4], dtamp::config::AgentKind::Dtamp)).unwrap_err());
    assert!(err.contains("play_lmp") && err.contains("no DTAMP networks"), "{err}");
    let err = format!("{:#}", dtamp::eval::evaluate(&eo(&reports[0], dtamp::config::AgentKind::PlayLmp)).unwrap_err());
    assert!(err.contains("dtamp_no_lmp") && err.contains("no Play-LMP"), "{err}");
    // The comparison holds one row per method.
    let methods = dtamp::eval::compare::compare(&reports).unwrap();
    assert_eq!(methods.len(), reports.len());
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn seeds_train_separately_and_are_compared_as_one_method() {
    let _guard = training();
    // Through the command line: `calvin-train --seeds 2` trains, evaluates and compares.
    let (mut cfg, root) = tiny("seeds");
    // Play-LMP: the cheapest method with an evaluation.
    cfg.train.method = dtamp::config::Method::PlayLmp;
    cfg.train.lmp_steps = 4;
    cfg.eval.rollouts = Some(2);
    std::fs::create_dir_all(&root).unwrap();
    let config = root.join("seeds.toml");
    std::fs::write(&config, cfg.to_toml()).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dtamp"))
        .args(["calvin-train", "--seeds", "2", "--seed", "3", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(root.join("runs"))
        .env("OMP_WAIT_POLICY", "PASSIVE")
        .output()
        .unwrap();
    let log = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{log}");
    for name in ["tiny-s3", "tiny-s4"] {
        assert!(root.join("runs").join(name).join("eval/report.json").exists(), "runs are named by seed: {log}");
    }
    let dir = root.join("runs/tiny-seeds");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("compare.json")).unwrap()).unwrap();
    let methods = json.as_array().unwrap();
    assert_eq!(methods.len(), 1, "two seeds of one method are one row: {json}");
    assert_eq!(methods[0]["seeds"].as_array().unwrap().len(), 2);
    assert!(dir.join("compare.md").exists() && dir.join("compare.png").exists());
    let _ = std::fs::remove_dir_all(&root);
}
