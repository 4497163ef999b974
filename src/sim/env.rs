//! `Env`: one CALVIN-like tabletop environment — physics, the relative/absolute TCP controller,
//! button/switch logic, observations, optional offscreen rendering and exact state snapshots.
//!
//! Control semantics follow CALVIN (`use_target_pose: true`): a relative action
//! `(dx, dy, dz, droll, dpitch, dyaw, gripper)` in the world frame, scaled by 0.02 m and 0.05 rad
//! per unit, is added to an internal *target* pose (not the measured one). Damped-least-squares IK
//! maps the target to joint targets for the position-controlled arm, then `substeps` physics steps
//! run (30 Hz control at 240 Hz physics). Gripper +1 opens, −1 closes.
//!
//! (Design notes: docs/design.md, "Module notes", `sim/env.rs`.)

use super::config::{RenderConfig, SimConfig};
use super::math::{self, Vec3};
use super::render::{Camera, Lamps, RenderError, Renderer};
use super::robot::{IkParams, Kinematics};
use super::scene::{Block, FINGER_OPEN, HOME_JOINTS, Part, Scene};
use super::state::{Logic, SimState, StateError};
use super::tasks::{BlockInfo, CONTACT_TOLERANCE, PartSet, SceneInfo};
use mujoco_rs::mujoco_c::mjtState;
use mujoco_rs::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// Length of `robot_obs` (CALVIN layout, see `robot_obs`).
pub const ROBOT_OBS_DIM: usize = 15;
/// Length of `scene_obs` (CALVIN layout, see `scene_obs`).
pub const SCENE_OBS_DIM: usize = 24;
/// Action length: xyz, roll/pitch/yaw, gripper.
pub const ACTION_DIM: usize = 7;

/// Button "pressed" above half travel (CALVIN: (ll + ul) / 2).
pub const BUTTON_PRESSED_Q: f64 = 0.01;
/// Switch "on" above half travel.
pub const SWITCH_ON_Q: f64 = 0.044;

const STATE_SPEC: u32 = mjtState::mjSTATE_INTEGRATION as u32;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("bad action {action:?}: {reason}")]
    BadAction { action: Vec<f64>, reason: String },
    #[error("physics diverged at t = {time:.4} s: {detail}")]
    Diverged { time: f64, detail: String },
    #[error("rendering: {0}")]
    Render(#[from] RenderError),
    #[error("sim_state: {0}")]
    State(#[from] StateError),
    #[error("this environment was created without a renderer")]
    NoRenderer,
}

/// A surface blocks are placed on by `reset(seed)`: an axis-aligned box of centre positions.
#[derive(Debug, Clone, Copy)]
pub struct Surface {
    pub name: &'static str,
    pub min: [f64; 2],
    pub max: [f64; 2],
}

/// CALVIN scene D sampling surfaces (world, z = 0.46 for a block centre). The shelf boxes end at
/// y = 0.10 instead of CALVIN's 0.12: deeper in, our arm's wrist meets the cabinet top plate.
pub const SURFACES: [Surface; 3] = [
    Surface { name: "table", min: [0.00, -0.15], max: [0.35, -0.03] },
    Surface { name: "slider_left", min: [-0.32, 0.05], max: [-0.16, 0.10] },
    Surface { name: "slider_right", min: [-0.05, 0.05], max: [0.13, 0.10] },
];
/// Centre height of a block resting on the table or the shelf.
pub const BLOCK_REST_Z: f64 = 0.46;
/// Block footprints on the shelf must stay behind the sliding door and inside the compartment.
const SHELF_FOOTPRINT_MIN: [f64; 2] = [-0.40, 0.040];
const SHELF_FOOTPRINT_MAX: [f64; 2] = [0.165, 0.155];

/// Articulation and light settings for `Env::reset_with`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Articulation {
    pub slide: f64,
    pub drawer: f64,
    pub led: bool,
    pub bulb: bool,
}

/// A block pose: centre position and yaw (roll = pitch = 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockPose {
    pub pos: Vec3,
    pub yaw: f64,
}

/// Camera images of one frame (upright RGB, row-major).
#[derive(Debug, Clone, PartialEq)]
pub struct Images {
    pub static_size: u32,
    pub gripper_size: u32,
    pub rgb_static: Vec<u8>,
    pub rgb_gripper: Vec<u8>,
}

impl Images {
    pub fn new(static_size: u32, gripper_size: u32) -> Images {
        Images {
            static_size,
            gripper_size,
            rgb_static: vec![0; (static_size * static_size * 3) as usize],
            rgb_gripper: vec![0; (gripper_size * gripper_size * 3) as usize],
        }
    }
}

pub struct Env {
    scene: Arc<Scene>,
    cfg: SimConfig,
    ik: IkParams,
    kin: Kinematics,
    data: MjData<Arc<MjModel>>,
    logic: Logic,
    target_pos: Vec3,
    target_euler: Vec3,
    gripper_action: f64,
    renderer: Option<Renderer>,
    physics_len: usize,
    control_dt: f64,
}

impl Env {
    /// An environment without cameras (physics only).
    pub fn new(scene: Arc<Scene>, config: &SimConfig) -> Env {
        let model = Arc::clone(&scene.model);
        let data = MjData::new(model);
        let physics_len = scene.model.state_size(STATE_SPEC);
        let control_dt = scene.timestep() * config.substeps as f64;
        let mut env = Env {
            kin: Kinematics::from_scene(&scene),
            ik: IkParams {
                iterations: config.ik_iterations,
                damping: config.ik_damping,
                null_gain: config.ik_null_gain,
            },
            scene,
            cfg: config.clone(),
            data,
            logic: Logic::default(),
            target_pos: [0.0; 3],
            target_euler: [0.0; 3],
            gripper_action: 1.0,
            renderer: None,
            physics_len,
            control_dt,
        };
        env.reset(0);
        env
    }

    /// An environment with both cameras at the sizes in `render`. Must be created on the thread
    /// that renders (the GL context is bound to it).
    pub fn with_renderer(scene: Arc<Scene>, config: &SimConfig, render: &RenderConfig) -> Result<Env, SimError> {
        let renderer = Renderer::new(&scene, render.static_size, render.gripper_size)?;
        let mut env = Env::new(scene, config);
        env.renderer = Some(renderer);
        Ok(env)
    }

    pub fn scene(&self) -> &Arc<Scene> {
        &self.scene
    }

    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    pub fn kinematics(&self) -> &Kinematics {
        &self.kin
    }

    /// Seconds per control step (1/30 s by default).
    pub fn control_dt(&self) -> f64 {
        self.control_dt
    }

    pub fn has_renderer(&self) -> bool {
        self.renderer.is_some()
    }

    // ------------------------------------------------------------------ reset

    /// Resets to the home posture with everything closed and off, and places the blocks at
    /// random the way CALVIN's `reset()` does: each block picks one of the surfaces table /
    /// slider-left / slider-right uniformly, a uniform position in it and a uniform yaw; all blocks
    /// are redrawn until no two overlap. Deterministic in `seed`.
    pub fn reset(&mut self, seed: u64) {
        let poses = sample_block_poses(&self.scene, seed);
        self.reset_with_blocks(&poses);
    }

    /// Resets to the home posture and puts the blocks at the given poses.
    pub fn reset_with_blocks(&mut self, poses: &[BlockPose; 3]) {
        self.reset_with(poses, &Articulation::default());
    }

    /// Resets to the home posture, puts the blocks at the given poses (world frame; a block may be
    /// placed inside the open drawer or on another block) and sets the articulations and lights —
    /// CALVIN's reset from a symbolic state: a lit bulb puts the switch up, the button is released.
    /// Then `settle_steps` physics steps let everything come to rest.
    pub fn reset_with(&mut self, poses: &[BlockPose; 3], art: &Articulation) {
        self.data.reset();
        let ids = self.scene.ids.clone();
        {
            let qpos = self.data.qpos_mut();
            for k in 0..7 {
                qpos[ids.arm_qpos[k]] = HOME_JOINTS[k];
            }
            qpos[ids.finger_qpos[0]] = FINGER_OPEN;
            qpos[ids.finger_qpos[1]] = FINGER_OPEN;
            qpos[ids.slide_qpos] = art.slide;
            qpos[ids.drawer_qpos] = art.drawer;
            qpos[ids.switch_qpos] = if art.bulb { 0.088 } else { 0.0 };
            for (b, pose) in ids.blocks.iter().zip(poses) {
                let q = math::euler_to_quat([0.0, 0.0, pose.yaw]);
                qpos[b.qpos_adr..b.qpos_adr + 3].copy_from_slice(&pose.pos);
                qpos[b.qpos_adr + 3..b.qpos_adr + 7].copy_from_slice(&q);
            }
        }
        {
            let ctrl = self.data.ctrl_mut();
            for k in 0..7 {
                ctrl[ids.arm_act[k]] = HOME_JOINTS[k];
            }
            ctrl[ids.gripper_act] = FINGER_OPEN;
        }
        for _ in 0..self.cfg.settle_steps {
            self.data.step();
        }
        // SAFETY: writing the simulation clock is a plain field store.
        unsafe { self.data.ffi_mut().time = 0.0 };
        self.data.step1();
        self.logic = Logic { led: art.led, bulb: art.bulb, button_pressed: false, switch_on: art.bulb };
        let (pos, rot) = self.tcp_pose_rot();
        self.target_pos = pos;
        self.target_euler = math::mat_to_euler(&rot);
        self.gripper_action = 1.0;
    }

    /// World position of a geom's centre.
    pub fn geom_pos(&self, geom: usize) -> Vec3 {
        self.data.geom_xpos()[geom]
    }

    /// Restores a snapshot exactly (physics, controller target, lights).
    pub fn reset_to(&mut self, state: &SimState) -> Result<(), SimError> {
        if state.physics.len() != self.physics_len {
            return Err(StateError::Length { got: state.physics.len(), want: self.physics_len }.into());
        }
        if let Some(i) = state.physics.iter().position(|x| !x.is_finite()) {
            return Err(StateError::NonFinite(i).into());
        }
        self.data
            .set_state(&state.physics, STATE_SPEC)
            .map_err(|_| StateError::Length { got: state.physics.len(), want: self.physics_len })?;
        self.data.step1();
        self.logic = state.logic;
        self.target_pos = state.target_pos;
        self.target_euler = state.target_euler;
        self.gripper_action = state.gripper_action;
        Ok(())
    }

    /// Snapshot of the current state.
    pub fn state(&self) -> SimState {
        SimState {
            physics: self.data.state(STATE_SPEC).into_vec(),
            logic: self.logic,
            target_pos: self.target_pos,
            target_euler: self.target_euler,
            gripper_action: self.gripper_action,
        }
    }

    /// Number of `f64`s in the physics part of a `SimState`.
    pub fn physics_state_len(&self) -> usize {
        self.physics_len
    }

    // ------------------------------------------------------------------ step

    /// One 30 Hz control step with a CALVIN relative action (world frame).
    ///
    /// Validation: the action must have 7 finite values, else `BadAction` and the state is left
    /// untouched. Out-of-range values are clipped to [-1, 1] (as CALVIN's dataset actions are);
    /// the gripper is binarised, ≥ 0 → open (+1), < 0 → close (−1), as TACO-RL's env does.
    pub fn step(&mut self, action: &[f64]) -> Result<(), SimError> {
        validate(action)?;
        let c = |x: f64| x.clamp(-1.0, 1.0);
        let mut pos = self.target_pos;
        let mut euler = self.target_euler;
        for k in 0..3 {
            pos[k] += c(action[k]) * self.cfg.max_rel_pos;
            euler[k] += c(action[k + 3]) * self.cfg.max_rel_orn;
        }
        self.control(pos, euler, binarise(action[6]))
    }

    /// One control step with an absolute TCP target `(x, y, z, roll, pitch, yaw, gripper)`.
    /// The position is clamped to the configured workspace box; the gripper is binarised.
    pub fn step_absolute(&mut self, action: &[f64]) -> Result<(), SimError> {
        validate(action)?;
        self.control([action[0], action[1], action[2]], [action[3], action[4], action[5]], binarise(action[6]))
    }

    fn control(&mut self, target_pos: Vec3, target_euler: Vec3, gripper: f64) -> Result<(), SimError> {
        let ids = &self.scene.ids;
        let mut pos = target_pos;
        for k in 0..3 {
            pos[k] = pos[k].clamp(self.cfg.workspace_min[k], self.cfg.workspace_max[k]);
        }
        self.target_pos = pos;
        self.target_euler = target_euler;
        self.gripper_action = gripper;

        let mut q_prev = [0.0; 7];
        {
            let ctrl = self.data.ctrl();
            for k in 0..7 {
                q_prev[k] = ctrl[ids.arm_act[k]];
            }
        }
        let rot = math::euler_to_mat(target_euler);
        let q_ik = self.kin.solve(&q_prev, pos, &rot, &self.ik);
        // Joint-speed limit: scale the whole step so the fastest joint moves at max_joint_vel
        // (scaling keeps the direction of motion, so the TCP stays on its path).
        let max_dq = self.cfg.max_joint_vel * self.control_dt;
        let largest = (0..7).map(|k| (q_ik[k] - q_prev[k]).abs()).fold(0.0, f64::max);
        let scale = if largest > max_dq { max_dq / largest } else { 1.0 };
        {
            let ctrl = self.data.ctrl_mut();
            for k in 0..7 {
                ctrl[ids.arm_act[k]] = q_prev[k] + scale * (q_ik[k] - q_prev[k]);
            }
            ctrl[ids.gripper_act] = if gripper > 0.0 { FINGER_OPEN } else { 0.0 };
        }

        let warn_before = self.divergence_warnings();
        for i in 0..self.cfg.substeps {
            if i > 0 {
                self.data.step1();
            }
            self.data.step2();
        }
        self.data.step1();
        self.check_divergence(warn_before)?;
        self.update_logic();
        Ok(())
    }

    fn divergence_warnings(&self) -> i32 {
        let w = self.data.warning();
        w[MjtWarning::mjWARN_BADQPOS as usize].number
            + w[MjtWarning::mjWARN_BADQVEL as usize].number
            + w[MjtWarning::mjWARN_BADQACC as usize].number
    }

    fn check_divergence(&self, warn_before: i32) -> Result<(), SimError> {
        let time = self.data.ffi().time;
        if self.divergence_warnings() > warn_before {
            return Err(SimError::Diverged { time, detail: "MuJoCo reported a bad qpos/qvel/qacc and reset".into() });
        }
        if let Some(i) = self.data.qpos().iter().position(|x| !x.is_finite()) {
            return Err(SimError::Diverged { time, detail: format!("qpos[{i}] is not finite") });
        }
        if let Some(i) = self.data.qvel().iter().position(|x| !x.is_finite()) {
            return Err(SimError::Diverged { time, detail: format!("qvel[{i}] is not finite") });
        }
        Ok(())
    }

    /// Button → LED toggles on the rising edge of "pressed"; switch → bulb follows the level.
    fn update_logic(&mut self) {
        let ids = &self.scene.ids;
        let qpos = self.data.qpos();
        let pressed = qpos[ids.button_qpos] > BUTTON_PRESSED_Q;
        if pressed && !self.logic.button_pressed {
            self.logic.led = !self.logic.led;
        }
        self.logic.button_pressed = pressed;
        let on = qpos[ids.switch_qpos] > SWITCH_ON_Q;
        if on != self.logic.switch_on {
            self.logic.switch_on = on;
            self.logic.bulb = on;
        }
    }

    // ------------------------------------------------------------------ observations

    pub fn logic(&self) -> Logic {
        self.logic
    }

    /// Measured TCP position and orientation (world).
    pub fn tcp_pose_rot(&self) -> (Vec3, math::Mat3) {
        let s = self.scene.ids.tcp_site;
        (self.data.site_xpos()[s], math::mat_from_slice(&self.data.site_xmat()[s]))
    }

    /// The controller's integrated target pose (position, CALVIN Euler).
    pub fn target_pose(&self) -> (Vec3, Vec3) {
        (self.target_pos, self.target_euler)
    }

    pub fn arm_joints(&self) -> [f64; 7] {
        let qpos = self.data.qpos();
        std::array::from_fn(|k| qpos[self.scene.ids.arm_qpos[k]])
    }

    /// Gripper opening width (sum of both fingers, 0 … 0.08 m).
    pub fn gripper_width(&self) -> f64 {
        let qpos = self.data.qpos();
        qpos[self.scene.ids.finger_qpos[0]] + qpos[self.scene.ids.finger_qpos[1]]
    }

    /// CALVIN `robot_obs` (15): TCP xyz, TCP Euler xyz, gripper width, 7 arm joints, last gripper
    /// action.
    pub fn robot_obs(&self) -> [f64; ROBOT_OBS_DIM] {
        let mut o = [0.0; ROBOT_OBS_DIM];
        let (p, r) = self.tcp_pose_rot();
        o[..3].copy_from_slice(&p);
        o[3..6].copy_from_slice(&math::mat_to_euler(&r));
        o[6] = self.gripper_width();
        o[7..14].copy_from_slice(&self.arm_joints());
        o[14] = self.gripper_action;
        o
    }

    /// CALVIN `scene_obs` (24): door, drawer, button, switch joints, bulb, LED, then red, blue and
    /// pink blocks as (x, y, z, Euler xyz).
    pub fn scene_obs(&self) -> [f64; SCENE_OBS_DIM] {
        let ids = &self.scene.ids;
        let qpos = self.data.qpos();
        let mut o = [0.0; SCENE_OBS_DIM];
        o[0] = qpos[ids.slide_qpos];
        o[1] = qpos[ids.drawer_qpos];
        o[2] = qpos[ids.button_qpos];
        o[3] = qpos[ids.switch_qpos];
        o[4] = f64::from(u8::from(self.logic.bulb));
        o[5] = f64::from(u8::from(self.logic.led));
        for (k, b) in ids.blocks.iter().enumerate() {
            let base = 6 + 6 * k;
            o[base..base + 3].copy_from_slice(&self.data.xpos()[b.body]);
            o[base + 3..base + 6].copy_from_slice(&math::quat_to_euler(self.data.xquat()[b.body]));
        }
        o
    }

    /// CALVIN's info dict for the oracle: block poses, velocities and contact sets, what the
    /// robot touches, door joints and lights.
    pub fn info(&self) -> SceneInfo {
        let ids = &self.scene.ids;
        let geom_body = self.scene.model.geom_bodyid();
        let mut block_contacts = [PartSet::EMPTY; 3];
        let mut robot_contacts = PartSet::EMPTY;
        for c in self.data.contact() {
            if c.dist >= CONTACT_TOLERANCE {
                continue;
            }
            let p1 = ids.body_part[geom_body[c.geom[0] as usize] as usize];
            let p2 = ids.body_part[geom_body[c.geom[1] as usize] as usize];
            if p1 == p2 {
                continue;
            }
            for (a, b) in [(p1, p2), (p2, p1)] {
                match a {
                    Part::Block(k) => block_contacts[k.index()].insert(b),
                    Part::Robot => robot_contacts.insert(b),
                    _ => {}
                }
            }
        }
        let qvel = self.data.qvel();
        let qpos = self.data.qpos();
        let blocks = std::array::from_fn(|k| {
            let b = &ids.blocks[k];
            BlockInfo {
                pos: self.data.xpos()[b.body],
                rot: math::mat_from_slice(&self.data.xmat()[b.body]),
                lin_vel: [qvel[b.dof_adr], qvel[b.dof_adr + 1], qvel[b.dof_adr + 2]],
                ang_vel: [qvel[b.dof_adr + 3], qvel[b.dof_adr + 4], qvel[b.dof_adr + 5]],
                contacts: block_contacts[k],
            }
        });
        SceneInfo {
            blocks,
            robot_contacts,
            slide: qpos[ids.slide_qpos],
            drawer: qpos[ids.drawer_qpos],
            led: self.logic.led,
            bulb: self.logic.bulb,
        }
    }

    /// Position of a block's centre.
    pub fn block_pos(&self, block: Block) -> Vec3 {
        self.data.xpos()[self.scene.ids.blocks[block.index()].body]
    }

    // ------------------------------------------------------------------ rendering

    /// Renders one camera into `out` (`size × size × 3` bytes, upright RGB).
    pub fn render(&mut self, cam: Camera, out: &mut [u8]) -> Result<(), SimError> {
        let lamps = Lamps { led: self.logic.led, bulb: self.logic.bulb };
        let r = self.renderer.as_mut().ok_or(SimError::NoRenderer)?;
        r.render_into(&mut self.data, lamps, cam, out)?;
        Ok(())
    }

    /// Renders both cameras into `images` (no allocation).
    pub fn render_images(&mut self, images: &mut Images) -> Result<(), SimError> {
        self.render(Camera::Static, &mut images.rgb_static)?;
        self.render(Camera::Gripper, &mut images.rgb_gripper)
    }

    /// A fresh `Images` buffer at this environment's camera sizes.
    pub fn new_images(&self) -> Result<Images, SimError> {
        let r = self.renderer.as_ref().ok_or(SimError::NoRenderer)?;
        Ok(Images::new(r.size(Camera::Static), r.size(Camera::Gripper)))
    }
}

fn validate(action: &[f64]) -> Result<(), SimError> {
    if action.len() != ACTION_DIM {
        return Err(SimError::BadAction {
            action: action.to_vec(),
            reason: format!("expected {ACTION_DIM} values, got {}", action.len()),
        });
    }
    if let Some(i) = action.iter().position(|x| !x.is_finite()) {
        return Err(SimError::BadAction { action: action.to_vec(), reason: format!("value {i} is not finite") });
    }
    Ok(())
}

fn binarise(g: f64) -> f64 {
    if g >= 0.0 { 1.0 } else { -1.0 }
}

/// CALVIN-style random block placement (see `Env::reset`).
pub fn sample_block_poses(scene: &Scene, seed: u64) -> [BlockPose; 3] {
    sample_block_poses_on(scene, seed, &SURFACES)
}

/// Random block placement as `sample_block_poses`, on the given surfaces (index 0 the table, the
/// others on the shelf).
pub fn sample_block_poses_on(scene: &Scene, seed: u64, surfaces_in: &[Surface; 3]) -> [BlockPose; 3] {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let halves: Vec<[f64; 3]> = scene.ids.blocks.iter().map(|b| b.half_size).collect();
    for _ in 0..1000 {
        let mut poses = [BlockPose { pos: [0.0; 3], yaw: 0.0 }; 3];
        let mut surfaces = [0usize; 3];
        for k in 0..3 {
            let s = rng.random_range(0..surfaces_in.len());
            let surf = &surfaces_in[s];
            let x = rng.random_range(surf.min[0]..surf.max[0]);
            let y = rng.random_range(surf.min[1]..surf.max[1]);
            let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            poses[k] = BlockPose { pos: [x, y, BLOCK_REST_Z], yaw };
            surfaces[k] = s;
        }
        if placement_ok(&poses, &surfaces, &halves) {
            return poses;
        }
    }
    // CALVIN gives up after 1000 draws as well; fall back to its scene-D eval poses.
    [
        BlockPose { pos: [0.05, -0.12, BLOCK_REST_Z], yaw: 1.57 },
        BlockPose { pos: [0.23, -0.12, BLOCK_REST_Z], yaw: 0.0 },
        BlockPose { pos: [0.10, 0.08, BLOCK_REST_Z], yaw: 1.57 },
    ]
}

fn footprint(p: &BlockPose, half: &[f64; 3]) -> [[f64; 2]; 4] {
    let (s, c) = p.yaw.sin_cos();
    let mut out = [[0.0; 2]; 4];
    for (i, (sx, sy)) in [(1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0)].iter().enumerate() {
        let (lx, ly) = (sx * half[0], sy * half[1]);
        out[i] = [p.pos[0] + c * lx - s * ly, p.pos[1] + s * lx + c * ly];
    }
    out
}

/// Separating-axis test of two yawed rectangles, with a small clearance.
fn footprints_overlap(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4], clearance: f64) -> bool {
    for poly in [a, b] {
        for i in 0..4 {
            let p0 = poly[i];
            let p1 = poly[(i + 1) % 4];
            let n = [p1[1] - p0[1], p0[0] - p1[0]];
            let len = (n[0] * n[0] + n[1] * n[1]).sqrt();
            let n = [n[0] / len, n[1] / len];
            let proj = |q: &[[f64; 2]; 4]| {
                q.iter()
                    .map(|v| v[0] * n[0] + v[1] * n[1])
                    .fold((f64::MAX, f64::MIN), |(lo, hi), x| (lo.min(x), hi.max(x)))
            };
            let (alo, ahi) = proj(a);
            let (blo, bhi) = proj(b);
            if ahi + clearance < blo || bhi + clearance < alo {
                return false;
            }
        }
    }
    true
}

fn placement_ok(poses: &[BlockPose; 3], surfaces: &[usize; 3], halves: &[[f64; 3]]) -> bool {
    let fps: Vec<[[f64; 2]; 4]> = poses.iter().zip(halves).map(|(p, h)| footprint(p, h)).collect();
    for (k, fp) in fps.iter().enumerate() {
        if surfaces[k] != 0 {
            let inside = fp.iter().all(|v| {
                (SHELF_FOOTPRINT_MIN[0]..=SHELF_FOOTPRINT_MAX[0]).contains(&v[0])
                    && (SHELF_FOOTPRINT_MIN[1]..=SHELF_FOOTPRINT_MAX[1]).contains(&v[1])
            });
            if !inside {
                return false;
            }
        }
    }
    for i in 0..3 {
        for j in (i + 1)..3 {
            if footprints_overlap(&fps[i], &fps[j], 0.005) {
                return false;
            }
        }
    }
    true
}
