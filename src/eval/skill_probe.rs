//! `dtamp probe-skills`: which part of a skill model fails — fitting or closed-loop execution.
//!
//! For recorded windows [f, f + D) (D = `eval.skill_duration`, at most `lmp.window`) of the training
//! and validation episodes, the recognition network's skill z of the window is decoded twice:
//! *teacher-forced* on the recorded frames (the decoder's action error against the recorded
//! actions, beside the error of always answering 0), and in *closed loop* from the recorded
//! simulator state of frame f for D steps (the TCP's distance to where the recorded play put it at
//! f + D, beside re-executing the recorded commands and holding still). A decoder that fits but
//! drifts in closed loop compounds its errors; one that does not fit is under-trained or cannot
//! read its inputs.

use crate::agent::play_lmp::LmpPolicy;
use crate::agent::skill_replay::recognise;
use crate::agent::{DecoderInput, Observation, SkillState, decode_step, recorded_observation, to_vec};
use crate::data::features::state_features;
use crate::data::store::Dataset;
use crate::nn::models::lmp::SkillAction;
use crate::nn::rng::Noise;
use crate::run::{ProbeTarget, load_lmp};
use crate::sim::env::Env;
use crate::sim::scene::Scene;
use crate::sim::state::SimState;
use crate::util::atomic_write;
use anyhow::{Context, Result, bail};
use burn::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::Arc;

/// What `dtamp probe-skills` is asked (the command line's argument struct).
#[derive(Debug, Clone, clap::Args)]
pub struct SkillProbeOpts {
    /// A run with a Play-LMP model, its dataset, and the output folder for skill_probe.md /
    /// skill_probe.json (default: RUN/probe-skills).
    #[command(flatten)]
    pub target: ProbeTarget,
    /// Windows per split (spread evenly over the split's frames).
    #[arg(long, default_value_t = 200)]
    pub windows: usize,
    /// How the decoder's output becomes the action (default: the run's `eval.skill_action`).
    #[arg(long)]
    pub skill_action: Option<SkillAction>,
}

/// One split's figures (means over its windows).
#[derive(Debug, Clone, Serialize)]
pub struct SplitProbe {
    pub split: String,
    pub windows: usize,
    /// Teacher-forced mean squared error of the decoder's six end-effector dims.
    pub teacher_mse: f64,
    /// The same error of the all-zero action (the recorded actions' mean square).
    pub zero_mse: f64,
    /// Share of steps whose gripper command matches the recorded one (teacher-forced).
    pub gripper_agree: f64,
    /// Closed loop: TCP distance (cm) after D steps to the recorded TCP at f + D.
    pub closed_cm: f64,
    /// The same after re-executing the recorded commands (≈ 0: the harness).
    pub replay_cm: f64,
    /// The same holding still (how far the recorded play moved).
    pub zero_cm: f64,
    /// Share of windows whose closed-loop TCP ends nearer the recorded one than holding still.
    pub closed_beats_zero: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SkillProbeReport {
    pub run: String,
    pub dataset: String,
    pub skill_duration: usize,
    pub skill_action: String,
    pub splits: Vec<SplitProbe>,
}

impl SkillProbeReport {
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "# Skill probe: {}\n\nDataset `{}`, windows of D = {} steps, decoder action rule `{}`.\n\n\
             | split | windows | teacher-forced MSE | zero-action MSE | gripper agree | closed loop (cm) | replay (cm) | hold still (cm) | closed < still |\n\
             |---|---|---|---|---|---|---|---|---|\n",
            self.run, self.dataset, self.skill_duration, self.skill_action
        );
        for p in &self.splits {
            s += &format!(
                "| {} | {} | {:.4} | {:.4} | {:.1} % | {:.2} | {:.2} | {:.2} | {:.1} % |\n",
                p.split,
                p.windows,
                p.teacher_mse,
                p.zero_mse,
                100.0 * p.gripper_agree,
                p.closed_cm,
                p.replay_cm,
                p.zero_cm,
                100.0 * p.closed_beats_zero
            );
        }
        s
    }
}

/// Runs the probe and writes its report (the output folder is made before any work).
pub fn probe_skills(o: &SkillProbeOpts, device: &Device) -> Result<SkillProbeReport> {
    if o.windows == 0 {
        bail!("--windows 0: the probe needs at least one window per split");
    }
    let out = o.target.out_dir("probe-skills")?;
    let (cfg, policy) = load_lmp(&o.target.run, device)?;
    let data_dir = o.target.dataset.clone().unwrap_or_else(|| PathBuf::from(&cfg.train.dataset));
    let ds = Dataset::open(&data_dir).with_context(|| format!("opening the dataset {}", data_dir.display()))?;
    super::check_compatible(&cfg, &ds, "the dataset")?;
    // One skill: `eval.skill_duration` steps, at most the windows the skill model was trained on.
    let d = cfg.eval.skill_duration.min(policy.nn.lmp.window);
    if policy.nn.obs == crate::nn::config::ObsMode::Rgb {
        bail!(
            "{}: probe-skills runs state-observation skill models only (this run reads images)",
            o.target.run.display()
        );
    }
    let rule = o.skill_action.unwrap_or(cfg.eval.skill_action);
    let scene = Scene::load(cfg.render.static_size.max(cfg.render.gripper_size))?;
    let mut splits = Vec::new();
    for (name, validation) in [("training", false), ("validation", true)] {
        let starts = window_starts(&ds, validation, d, o.windows);
        if starts.is_empty() {
            continue;
        }
        let mut sums = [0f64; 7];
        for chunk in starts.chunks(32) {
            let part = probe_chunk(&policy, &ds, &scene, &cfg.sim, chunk, d, rule)?;
            for (s, v) in sums.iter_mut().zip(part) {
                *s += v;
            }
        }
        let n = starts.len() as f64;
        splits.push(SplitProbe {
            split: name.into(),
            windows: starts.len(),
            teacher_mse: sums[0] / n,
            zero_mse: sums[1] / n,
            gripper_agree: sums[2] / n,
            closed_cm: sums[3] / n,
            replay_cm: sums[4] / n,
            zero_cm: sums[5] / n,
            closed_beats_zero: sums[6] / n,
        });
    }
    let report = SkillProbeReport {
        run: o.target.run.display().to_string(),
        dataset: data_dir.display().to_string(),
        skill_duration: d,
        skill_action: rule.name().into(),
        splits,
    };
    atomic_write(&out.join("skill_probe.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    atomic_write(&out.join("skill_probe.md"), report.markdown().as_bytes())?;
    Ok(report)
}

/// Up to `n` window starts f, evenly spread over the frames of the split's episodes where the
/// window [f, f + d] lies inside its episode.
fn window_starts(ds: &Dataset, validation: bool, d: usize, n: usize) -> Vec<usize> {
    let all: Vec<usize> = ds
        .meta
        .episodes
        .iter()
        .filter(|e| e.validation == validation && e.len > d + 1)
        .flat_map(|e| e.start..e.start + e.len - d - 1)
        .collect();
    let k = n.min(all.len());
    (0..k).map(|i| all[i * all.len() / k]).collect()
}

/// Per-window sums for one chunk of starts: teacher MSE, zero MSE, gripper agreement, closed /
/// replay / zero TCP error (cm), closed nearer than still (0/1).
fn probe_chunk(
    p: &LmpPolicy,
    ds: &Dataset,
    scene: &Arc<Scene>,
    sim: &crate::sim::config::SimConfig,
    starts: &[usize],
    d: usize,
    rule: SkillAction,
) -> Result<[f64; 7]> {
    let b = starts.len();
    let windows: Vec<(usize, usize)> = starts.iter().map(|&f| (f, d)).collect();
    let z = recognise(p, ds, &windows)?;
    let mut rng = ChaCha8Rng::seed_from_u64(0x5EED);
    let mut sums = [0f64; 7];

    // Teacher-forced: the decoder over the recorded frames [f, f + d).
    let mut frames = Vec::with_capacity(b * d);
    let mut recorded = Vec::with_capacity(b);
    for &f in starts {
        for t in 0..d {
            frames.push(recorded_observation(ds, p.nn.obs, f + t)?);
        }
        recorded.push(ds.rel_actions(f, f + d)?);
    }
    let refs: Vec<&Observation> = frames.iter().collect();
    let input = DecoderInput::new(&p.lmp.decoder, &p.nn, &p.state_norm, &p.device, &refs);
    let obs = input.frames.into_sequences(b, d);
    let proprio = input.proprio.map(|x| {
        let [_, _, k] = x.dims();
        x.reshape([b, d, k])
    });
    let zt = Tensor::from_data(TensorData::new(z.concat(), [b, z[0].len()]), &p.device);
    let (dist, _) = p.lmp.decoder.forward(&obs, proprio.as_ref(), zt, None);
    let actions = dist.action(rule, p.nn.lmp.log_scale_min, &mut Noise::Shared(&mut rng));
    let actions = to_vec(actions.reshape([b * d, 7]))?;
    for (i, rec) in recorded.iter().enumerate() {
        let (mut se, mut zero, mut grip) = (0.0, 0.0, 0.0);
        for (t, a) in rec.iter().enumerate() {
            let out = &actions[(i * d + t) * 7..(i * d + t + 1) * 7];
            for k in 0..6 {
                se += (out[k] as f64 - a[k]).powi(2);
                zero += a[k] * a[k];
            }
            grip += ((out[6] >= 0.0) == (a[6] >= 0.0)) as u8 as f64;
        }
        sums[0] += se / (6 * d) as f64;
        sums[1] += zero / (6 * d) as f64;
        sums[2] += grip / d as f64;
    }

    // Closed loop from each window's recorded state: decoder, recorded commands, still.
    let physics_len = SimState::physics_len_of(ds.meta.sim_state_len);
    let mut envs = Vec::with_capacity(3 * b);
    let mut executed = Vec::with_capacity(b);
    for &f in starts {
        executed.push(ds.exec_actions(f, f + d)?);
        let state = SimState::from_flat(&ds.low(f)?.sim_state, physics_len)
            .with_context(|| format!("{}: sim_state of frame {f}", ds.dir.display()))?;
        for _ in 0..3 {
            let mut env = Env::new(Arc::clone(scene), sim);
            env.reset_to(&state)?;
            envs.push(env);
        }
    }
    let mut hidden: Vec<SkillState> = vec![None; b];
    for t in 0..d {
        let obs: Vec<Observation> = (0..b)
            .map(|i| {
                let e = &envs[3 * i];
                Observation { image: Vec::new(), state: state_features(&e.robot_obs(), &e.scene_obs()) }
            })
            .collect();
        let refs: Vec<&Observation> = obs.iter().collect();
        let input = DecoderInput::new(&p.lmp.decoder, &p.nn, &p.state_norm, &p.device, &refs);
        let zs: Vec<&[f32]> = z.iter().map(Vec::as_slice).collect();
        let mut states: Vec<&mut SkillState> = hidden.iter_mut().collect();
        let acts = decode_step(&p.lmp.decoder, &p.nn, &input, &zs, &mut states, rule, &mut Noise::Shared(&mut rng))?;
        for (i, rec) in executed.iter().enumerate() {
            // Holding still keeps the gripper command of the window's first frame.
            envs[3 * i].step(&acts[i])?;
            envs[3 * i + 1].step(&rec[t])?;
            envs[3 * i + 2].step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, rec[0][6]])?;
        }
    }
    for (i, &f) in starts.iter().enumerate() {
        let goal = ds.low(f + d)?.robot_obs;
        let dist = |e: &Env| {
            let r = e.robot_obs();
            100.0 * ((r[0] - goal[0]).powi(2) + (r[1] - goal[1]).powi(2) + (r[2] - goal[2]).powi(2)).sqrt()
        };
        let (c, r, s) = (dist(&envs[3 * i]), dist(&envs[3 * i + 1]), dist(&envs[3 * i + 2]));
        sums[3] += c;
        sums[4] += r;
        sums[5] += s;
        sums[6] += (c < s) as u8 as f64;
    }
    Ok(sums)
}
