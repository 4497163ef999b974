//! Milestone-decoding dumps (`dtamp dump-milestones`) and rollout GIFs.
//!
//! A strip per pair: the top row is the start image, every planned milestone g_1 … g_goal decoded
//! by the image decoder, and the goal image; the bottom row shows the frames the agent actually saw
//! at each switch of its target milestone (green outline: reached within δ, red: τ_lim timeout),
//! and its last frame (outlined green on success).

use super::rollout::RolloutRecord;
use crate::agent::dtamp::DtampPolicy;
use crate::agent::milestones::SwitchCause;
use crate::viz::images::{Grid, chw_to_rgb};
use anyhow::{Context, Result, anyhow};
use burn::prelude::*;
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, RgbaImage};
use std::path::Path;

const GREEN: [u8; 3] = [40, 170, 60];
const RED: [u8; 3] = [210, 50, 40];

/// Decoded milestone images (H × W × 3 each) of a plan; `None` in state mode.
pub fn decode_plan(policy: &DtampPolicy, plan: &[Vec<f32>]) -> Result<Option<Vec<Vec<u8>>>> {
    if plan.is_empty() {
        return Ok(None);
    }
    let d = plan[0].len();
    let g = Tensor::from_data(TensorData::new(plan.concat(), [plan.len(), d]), &policy.device);
    let Some(img) = policy.dtamp.decode(g) else { return Ok(None) };
    let s = policy.nn.image_size;
    let v: Vec<f32> = img.try_into_vec_as::<f32>().map_err(|e| anyhow!("decoder output: {e:?}"))?;
    Ok(Some(v.chunks(3 * s * s).map(|c| chw_to_rgb(c, s)).collect()))
}

/// Writes the milestone strip of one rollout (its frames must have been kept).
pub fn write_strip(path: &Path, r: &RolloutRecord, milestones: &[Vec<u8>], size: usize) -> Result<()> {
    let top = milestones.len() + 2;
    let bottom = r.switches.len() + 1;
    let mut grid = Grid::new(top.max(bottom), 2, size, 2, 6);
    grid.put(0, 0, r.frames.first().context("rollout without frames")?);
    for (i, m) in milestones.iter().enumerate() {
        grid.put(i + 1, 0, m);
    }
    grid.put(top - 1, 0, &r.goal_image);
    for (i, sw) in r.switches.iter().enumerate() {
        let frame = r.frames.get(sw.step).or(r.frames.last()).expect("frames");
        grid.put(i, 1, frame);
        grid.outline(i, 1, if sw.cause == SwitchCause::Reached { GREEN } else { RED });
    }
    grid.put(bottom - 1, 1, r.frames.last().expect("frames"));
    if r.success {
        grid.outline(bottom - 1, 1, GREEN);
    }
    grid.save(path)
}

/// An animated GIF of a rollout: what the agent saw (left) beside the goal image (right), 15 fps.
pub fn write_gif(path: &Path, r: &RolloutRecord, size: u32) -> Result<()> {
    let s = size as usize;
    let tmp = path.with_extension("gif.tmp");
    {
        let file = std::fs::File::create(&tmp).with_context(|| format!("writing {}", tmp.display()))?;
        let mut enc = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
        enc.set_repeat(Repeat::Infinite)?;
        for frame in r.frames.iter().step_by(2) {
            let mut grid = Grid::new(2, 1, s, 2, 4);
            grid.put(0, 0, frame);
            grid.put(1, 0, &r.goal_image);
            let rgba: RgbaImage = image::DynamicImage::ImageRgb8(grid.image).to_rgba8();
            enc.encode_frame(Frame::from_parts(rgba, 0, 0, Delay::from_numer_denom_ms(1000, 15)))?;
        }
    }
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

/// The file `evaluate --record-plans` writes into the report folder.
pub const PLAN_LOG: &str = "plans.jsonl";

/// `plans.jsonl`: one JSON line per finished rollout with its initial plan's sampled rows
/// ([`RolloutRecord::planned`]; row 0 the start), appended as rollouts finish, so that a resumed
/// evaluation adds the rollouts it runs to the lines already there.
pub struct PlanLog {
    file: std::io::BufWriter<std::fs::File>,
    path: std::path::PathBuf,
}

#[derive(serde::Serialize)]
struct PlanLine<'a> {
    rollout: usize,
    start: usize,
    end: usize,
    n_tasks: u32,
    tasks: &'a [String],
    success: bool,
    rows: &'a [Vec<f32>],
}

impl PlanLog {
    pub fn create(path: &Path) -> Result<PlanLog> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("opening {}", path.display()))?;
        Ok(PlanLog { file: std::io::BufWriter::new(file), path: path.to_path_buf() })
    }

    /// Appends rollout `i`'s plan (flushed at once).
    pub fn append(&mut self, i: usize, r: &RolloutRecord) -> Result<()> {
        use std::io::Write;
        let line = PlanLine {
            rollout: i,
            start: r.start,
            end: r.end,
            n_tasks: r.n_tasks,
            tasks: &r.tasks,
            success: r.success,
            rows: &r.planned,
        };
        let write = |f: &mut std::io::BufWriter<std::fs::File>| -> std::io::Result<()> {
            serde_json::to_writer(&mut *f, &line)?;
            f.write_all(b"\n")?;
            f.flush()
        };
        write(&mut self.file).with_context(|| format!("writing {}", self.path.display()))
    }
}
