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

fn opts(root: &Path, steps: Option<usize>, resume: bool) -> TrainOpts {
    dtamp::nn::device::set_cpu_threads(1);
    TrainOpts {
        out: root.join("runs"),
        seed: 3,
        device: dtamp::nn::device::DeviceSpec::Cpu.device(),
        steps,
        resume,
        show_progress: false,
    }
}

#[test]
fn the_pipeline_runs_end_to_end_and_resumes_exactly() {
    let (cfg, root) = tiny("e2e");
    let s = calvin_train(&cfg, &opts(&root, None, false)).unwrap();
    let run = &s.run_dir;
    for f in ["config.toml", "metrics.jsonl", "loss_lmp.png", "loss_dtamp.png", "reconstructions.png", "timing.json"] {
        assert!(run.join(f).exists(), "{f} written");
    }
    assert!(Path::new(&cfg.train.dataset).join("dataset.h5").exists(), "the missing dataset was collected");
    assert!(s.lmp_first_last.0.is_finite() && s.dtamp_first_last.1.is_finite());
    let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    assert!(metrics.lines().any(|l| l.contains("\"stage\":\"dtamp\"") && l.contains("decoder")));

    // An interrupted run (stopped after 10 DTAMP updates) resumed to 16 equals the uninterrupted one.
    let (mut cfg2, root2) = tiny("resume");
    cfg2.train.dataset = cfg.train.dataset.clone();
    calvin_train(&cfg2, &opts(&root2, Some(10), false)).unwrap();
    // Damage the newest checkpoint: resume must fall back to the previous one.
    let ck = root2.join("runs/tiny/checkpoints/dtamp/step_00000010/model.bpk");
    let len = std::fs::metadata(&ck).unwrap().len();
    std::fs::write(&ck, vec![0u8; len as usize / 2]).unwrap();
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
        let obs = dtamp::nn::perception::Obs::Rgb(Tensor::from_data(TensorData::new(x, [1, 2, 3, s, s]), &dev));
        m.encode(&obs).try_into_vec_as::<f32>().unwrap()
    };
    let a = out(run.join("checkpoints/dtamp/step_00000016/model.bpk"));
    let b = out(s2.run_dir.join("checkpoints/dtamp/step_00000016/model.bpk"));
    assert_eq!(a, b, "resumed weights are identical to the uninterrupted run's");
    // Losses at the logged steps agree exactly too.
    let tail = |p: &Path| {
        std::fs::read_to_string(p)
            .unwrap()
            .lines()
            .rfind(|l| l.contains("\"step\":16") && l.contains("dtamp"))
            .unwrap()
            .to_string()
    };
    let (la, lb) = (tail(&run.join("metrics.jsonl")), tail(&s2.run_dir.join("metrics.jsonl")));
    assert_eq!(la.split("\"wait").next(), lb.split("\"wait").next());
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_dir_all(&root2);
}
