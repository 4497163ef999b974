//! `dtamp bench …`: throughput measurements printed as tables (never timing assertions in tests).

use crate::config::Config;
use crate::sim::{Env, Scene};
use anyhow::Result;
use mujoco_rs::prelude::*;
use std::sync::Arc;
use std::time::Instant;

/// Process CPU time in seconds (all threads, including llvmpipe's).
pub fn process_cpu_seconds() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes into the provided timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Wall and CPU time of `f`, run once.
pub fn measure<F: FnMut()>(mut f: F) -> (f64, f64) {
    let c0 = process_cpu_seconds();
    let t0 = Instant::now();
    f();
    (t0.elapsed().as_secs_f64(), process_cpu_seconds() - c0)
}

/// A smooth, deterministic exploratory action sequence (keeps the arm in its workspace).
pub fn wander_action(t: usize) -> [f64; 7] {
    let s = t as f64 / 30.0;
    [
        0.6 * (1.3 * s).sin(),
        0.6 * (0.9 * s + 1.0).sin(),
        0.5 * (1.7 * s + 2.0).sin(),
        0.3 * (0.7 * s).sin(),
        0.3 * (1.1 * s + 0.5).sin(),
        0.5 * (0.8 * s + 1.5).sin(),
        if (t / 45).is_multiple_of(2) { 1.0 } else { -1.0 },
    ]
}

pub struct SimBench {
    pub physics_steps_per_s: f64,
    pub control_steps_per_s: f64,
    pub control_cpu_ms: f64,
    pub render_steps_per_s: f64,
    pub render_cpu_ms: f64,
}

/// Physics steps/s, control steps/s without rendering, and with both cameras, on one thread.
pub fn bench_sim(config: &Config, steps: usize) -> Result<SimBench> {
    if steps == 0 {
        anyhow::bail!("bench sim --steps 0: nothing to time (need ≥ 1 control step)");
    }
    let scene = Scene::load(config.render.static_size.max(config.render.gripper_size))?;

    let mut data = MjData::new(Arc::clone(&scene.model));
    let physics_n = steps * config.sim.substeps;
    let (wall_p, _) = measure(|| {
        for _ in 0..physics_n {
            data.step();
        }
    });

    let mut env = Env::new(Arc::clone(&scene), &config.sim);
    let (wall_c, cpu_c) = measure(|| {
        for t in 0..steps {
            if env.step(&wander_action(t)).is_err() {
                env.reset(t as u64);
            }
        }
    });

    let mut env = Env::with_renderer(Arc::clone(&scene), &config.sim, &config.render)?;
    let mut images = env.new_images()?;
    let render_n = steps / 2;
    let (wall_r, cpu_r) = measure(|| {
        for t in 0..render_n {
            if env.step(&wander_action(t)).is_err() {
                env.reset(t as u64);
            }
            env.render_images(&mut images).expect("render");
        }
    });
    Ok(SimBench {
        physics_steps_per_s: physics_n as f64 / wall_p,
        control_steps_per_s: steps as f64 / wall_c,
        control_cpu_ms: 1e3 * cpu_c / steps as f64,
        render_steps_per_s: render_n as f64 / wall_r,
        render_cpu_ms: 1e3 * cpu_r / render_n as f64,
    })
}

pub fn print_sim(config: &Config, b: &SimBench) {
    let (s, g) = (config.render.static_size, config.render.gripper_size);
    println!("| measurement (one thread) | per second | CPU-ms per step |");
    println!("|---|---|---|");
    println!("| physics steps (dt 1/240 s) | {:.0} | {:.3} |", b.physics_steps_per_s, 1e3 / b.physics_steps_per_s);
    println!("| control steps, no rendering | {:.0} | {:.3} |", b.control_steps_per_s, b.control_cpu_ms);
    println!(
        "| control steps + both cameras ({s}×{s} + {g}×{g}) | {:.0} | {:.3} |",
        b.render_steps_per_s, b.render_cpu_ms
    );
    println!();
    println!(
        "CALVIN's PyBullet env: ~124 CPU-ms per step with both cameras → ours is {:.0}× cheaper.",
        124.0 / b.render_cpu_ms
    );
}

/// Collection throughput with 1 and 2 workers at the configured image sizes (8 episodes of
/// `frames / 8` frames, so that writing overlaps generation as in a real collection; frames/s counts
/// generation and writing, not the final index).
pub fn bench_collect(config: &Config, frames: usize) -> Result<()> {
    let mut cfg = config.clone();
    cfg.collect.episode_frames = (frames / 8).max(50);
    println!(
        "| workers | frames | seconds | frames/s | (render {}×{} + {}×{}, stored {}×{} + {}×{}) |",
        cfg.render.static_size,
        cfg.render.static_size,
        cfg.render.gripper_size,
        cfg.render.gripper_size,
        cfg.collect.static_size,
        cfg.collect.static_size,
        cfg.collect.gripper_size,
        cfg.collect.gripper_size
    );
    println!("|---|---|---|---|---|");
    for workers in [1usize, 2] {
        let dir = std::env::temp_dir().join(format!("dtamp-bench-collect-{}-{workers}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let scene = Scene::load(cfg.render.static_size.max(cfg.render.gripper_size))?;
        let factory: crate::sim::pool::EnvFactory = {
            let scene = Arc::clone(&scene);
            let cfg = cfg.clone();
            Arc::new(move |_| Env::with_renderer(Arc::clone(&scene), &cfg.sim, &cfg.render))
        };
        let pool = crate::sim::pool::EnvPool::new(workers, factory);
        std::fs::create_dir_all(&dir)?;
        let progress = Arc::new(crate::play::collect::Progress::default());
        let job_cfg = cfg.clone();
        let p2 = Arc::clone(&progress);
        let d2 = dir.clone();
        let deflate = cfg.collect.deflate;
        let t0 = Instant::now();
        let mut n = 0;
        pool.map_streaming(
            (0..8).collect(),
            move |env, e| crate::play::collect::generate_episode(env, &job_cfg, e, e as u64, &p2),
            |_, r| {
                if let Ok(ep) = r {
                    n += ep.len();
                    let _ = crate::data::store::write_episode(&d2, &ep, deflate);
                }
            },
            || {},
        );
        let secs = t0.elapsed().as_secs_f64();
        println!("| {workers} | {n} | {secs:.1} | {:.0} | |", n as f64 / secs);
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(())
}
