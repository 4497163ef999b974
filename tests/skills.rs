//! Scripted skills: each one completes its task (by the oracle) from random feasible states.

use dtamp::config::Config;
use dtamp::play::measure::measure_task;
use dtamp::play::teleop::Style;
use dtamp::sim::Scene;
use dtamp::sim::tasks::TASKS;
use rayon::prelude::*;

#[test]
fn every_skill_completes_its_task() {
    let cfg = Config::default_cpu();
    let scene = Scene::load(200).unwrap();
    let stats: Vec<_> =
        (0..TASKS.len()).into_par_iter().map(|t| measure_task(&cfg, &scene, t, 3, 11, Some(Style::EXACT))).collect();
    let mut total = (0, 0);
    for s in &stats {
        assert_eq!(s.attempts, 3, "{}: a feasible start state was found", s.task);
        assert!(s.successes >= 2, "{}: {}/{} successes", s.task, s.successes, s.attempts);
        total.0 += s.successes;
        total.1 += s.attempts;
    }
    assert!(total.0 as f64 >= 0.95 * total.1 as f64, "overall {}/{}", total.0, total.1);
}
