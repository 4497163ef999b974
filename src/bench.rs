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
    let scene = Scene::load(config.render.static_size.max(config.render.gripper_size))?;

    let mut data = MjData::new(Arc::clone(&scene.model));
    let physics_n = steps * config.sim.substeps;
    let (wall_p, _) = measure(|| {
        for _ in 0..physics_n {
            data.step();
        }
    });

    let mut env = Env::new(Arc::clone(&scene), config);
    let (wall_c, cpu_c) = measure(|| {
        for t in 0..steps {
            if env.step(&wander_action(t)).is_err() {
                env.reset(t as u64);
            }
        }
    });

    let mut env = Env::with_renderer(Arc::clone(&scene), config)?;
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
