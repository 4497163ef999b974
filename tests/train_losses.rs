//! Every loss term falls over a few hundred updates of the pipeline (tiny configuration).

use dtamp::config::Config;
use dtamp::train::metrics;
use dtamp::train::pipeline::{TrainOpts, calvin_train};
use std::path::Path;

#[test]
fn every_loss_term_decreases() {
    let mut cfg = Config::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.toml"))).unwrap();
    let root = std::env::temp_dir().join(format!("dtamp-train-losses-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    cfg.collect.static_size = 16;
    cfg.collect.gripper_size = 16;
    cfg.train.dataset = root.join("data").display().to_string();
    cfg.train.lmp_steps = 240;
    cfg.train.dtamp_steps = 240;
    cfg.train.log_every = 10;
    cfg.train.checkpoint_every = 240;
    dtamp::nn::device::set_cpu_threads(1);
    let opts = TrainOpts {
        out: root.join("runs"),
        seed: 1,
        device: dtamp::nn::device::DeviceSpec::Cpu.device(),
        steps: None,
        resume: false,
        lmp_from: None,
        show_progress: false,
        check_dataset: None,
    };
    let s = calvin_train(&cfg, &opts).unwrap();
    let m = metrics::read(&s.run_dir.join("metrics.jsonl")).unwrap();
    // Mean of the first and the last quarter of the logged values.
    let falls = |stage: &str, key: &str| {
        let v: Vec<f64> = m[stage][key].iter().map(|p| p[1]).collect();
        let q = (v.len() / 4).max(1);
        let (a, b) = (v[..q].iter().sum::<f64>() / q as f64, v[v.len() - q..].iter().sum::<f64>() / q as f64);
        assert!(b < a, "{stage}.{key} did not fall: {a:.5} → {b:.5} ({v:?})");
    };
    for key in ["nll", "total"] {
        falls("lmp", key);
    }
    for key in ["bc", "critic", "diffusion", "decoder", "total"] {
        falls("dtamp", key);
    }
    let _ = std::fs::remove_dir_all(&root);
}
