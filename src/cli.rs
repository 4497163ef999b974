//! Command-line interface: parsing only; each subcommand calls one function.

use crate::config::Config;
use crate::sim::{Camera, Env, Scene};
use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Parser, Debug)]
#[command(name = "dtamp", version, about = "DTAMP on a CALVIN-like MuJoCo tabletop")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Reset the scene, run a few scripted moves and write both cameras' PNGs.
    Render(RenderArgs),
    /// Benchmarks (printed as tables).
    Bench(BenchArgs),
}

#[derive(Args, Debug)]
pub struct ConfigArg {
    /// TOML config file (default: the embedded configs/default.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Seed of the random block placement.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder for the PNGs.
    #[arg(long, default_value = "out/render")]
    pub out: PathBuf,
    #[command(flatten)]
    pub config: ConfigArg,
}

#[derive(Args, Debug)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchWhat,
}

#[derive(Subcommand, Debug)]
pub enum BenchWhat {
    /// Physics steps/s, control steps/s without rendering and with both cameras, one thread.
    Sim {
        /// Control steps to time.
        #[arg(long, default_value_t = 3000)]
        steps: usize,
        #[command(flatten)]
        config: ConfigArg,
    },
    /// Neural modules: DTAMP/LMP update, DDPM vs DDIM planning and control-step latency.
    Nn {
        #[command(flatten)]
        args: crate::nn::bench::NnBenchArgs,
    },
}

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Render(a) => render(&a),
        Command::Bench(b) => match b.what {
            BenchWhat::Sim { steps, config } => {
                let cfg = Config::load_or_default(config.config.as_deref())?;
                let r = crate::bench::bench_sim(&cfg, steps)?;
                crate::bench::print_sim(&cfg, &r);
                Ok(())
            }
            BenchWhat::Nn { args } => {
                print!("{}", crate::nn::bench::markdown(&crate::nn::bench::run(&args)?));
                Ok(())
            }
        },
    }
}

/// Writes `rgb` (size × size × 3) as a PNG, atomically (temp file + rename).
pub fn write_png(path: &Path, size: u32, rgb: &[u8]) -> Result<()> {
    let img = image::RgbImage::from_raw(size, size, rgb.to_vec()).context("image buffer has the wrong size")?;
    let tmp = path.with_extension("png.tmp");
    img.save_with_format(&tmp, image::ImageFormat::Png).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

fn render(a: &RenderArgs) -> Result<()> {
    let cfg = Config::load_or_default(a.config.config.as_deref())?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let scene = Scene::load(cfg.render.static_size.max(cfg.render.gripper_size))?;
    let mut env = Env::with_renderer(Arc::clone(&scene), &cfg)?;
    env.reset(a.seed);
    let mut images = env.new_images()?;
    // (name, steps, action): a short scripted tour — reach over the table, descend, close.
    let phases: [(&str, usize, [f64; 7]); 4] = [
        ("reset", 0, [0.0; 7]),
        ("right", 12, [1.0, 0.3, 0.0, 0.0, 0.0, 0.0, 1.0]),
        ("down", 8, [0.0, 0.0, -1.0, 0.0, 0.0, 0.4, 1.0]),
        ("close", 10, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]),
    ];
    for (i, (name, steps, action)) in phases.iter().enumerate() {
        for _ in 0..*steps {
            env.step(action)?;
        }
        env.render_images(&mut images)?;
        for (cam, size, rgb) in [
            (Camera::Static, images.static_size, &images.rgb_static),
            (Camera::Gripper, images.gripper_size, &images.rgb_gripper),
        ] {
            let cam_name = if cam == Camera::Static { "static" } else { "gripper" };
            let path = a.out.join(format!("{i}_{name}_{cam_name}.png"));
            write_png(&path, size, rgb)?;
        }
    }
    println!("wrote {} PNGs to {}", 2 * phases.len(), a.out.display());
    Ok(())
}
