//! The teleoperator's hand: how a scripted operator moves the arm, the way a person with a VR
//! controller would. Every command is proportional to the *measured* TCP error toward the current
//! waypoint (position and CALVIN Euler orientation), saturated at the attempt's speed and ramped
//! up at the start of each motion, so commands taper smoothly near a waypoint instead of switching
//! to zero; temporally correlated (Ornstein–Uhlenbeck) noise runs on all six end-effector dims in
//! every phase (smaller in contact phases); the arm keeps correcting while the gripper moves;
//! pauses are rare and short and never exactly still. What a skill does with these motions is in
//! `skills`.
//!
//! (Design notes: docs/design.md, "Module notes", `play/teleop.rs`.)

use crate::sim::SimError;
use crate::sim::env::Env;
use crate::sim::math::{self, Vec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

/// Something that executes relative actions on an environment (directly, or while recording).
pub trait Actuator {
    fn env(&self) -> &Env;
    /// Executes `action`; `clean` is the same command without the operator's noise.
    fn act(&mut self, action: &[f64; 7], clean: &[f64; 7]) -> Result<(), SimError>;
}

impl<T: Actuator + ?Sized> Actuator for &mut T {
    fn env(&self) -> &Env {
        (**self).env()
    }
    fn act(&mut self, action: &[f64; 7], clean: &[f64; 7]) -> Result<(), SimError> {
        (**self).act(action, clean)
    }
}

/// Steps the environment directly.
pub struct Direct<'a>(pub &'a mut Env);

impl Actuator for Direct<'_> {
    fn env(&self) -> &Env {
        self.0
    }
    fn act(&mut self, action: &[f64; 7], _clean: &[f64; 7]) -> Result<(), SimError> {
        self.0.step(action)
    }
}

/// How one attempt is performed: the "play" variation, drawn per attempt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Style {
    /// Fraction of the maximal per-step motion in free space.
    pub speed: f64,
    /// Proportional gain: the share of the measured error commanded per step.
    pub gain: f64,
    /// Stationary standard deviation of the OU noise on each end-effector dim (action units) in
    /// free space; contact phases get `contact_noise` of it.
    pub noise: f64,
    pub contact_noise: f64,
    /// Timing jitter: precise phases run at their nominal speed times a factor in 1 ± `timing`.
    pub timing: f64,
    /// Probability of a short pause between phases, and its maximal length (steps).
    pub pause_prob: f64,
    pub pause_max: usize,
    /// Probability that a transit passes through a random via-point.
    pub via_prob: f64,
    /// Scale (0 … 1) of the per-attempt variation of approach heights and grasp points.
    pub vary: f64,
}

impl Style {
    /// No variation at all (tests and measurements of the bare skills).
    pub const EXACT: Style = Style {
        speed: 1.0,
        gain: 0.42,
        noise: 0.0,
        contact_noise: 0.0,
        timing: 0.0,
        pause_prob: 0.0,
        pause_max: 0,
        via_prob: 0.0,
        vary: 0.0,
    };

    /// A play style for one attempt.
    pub fn sample(rng: &mut ChaCha8Rng) -> Style {
        Style {
            speed: rng.random_range(0.7..1.0),
            gain: rng.random_range(0.34..0.5),
            noise: rng.random_range(0.04..0.14),
            contact_noise: 0.35,
            timing: 0.1,
            pause_prob: rng.random_range(0.0..0.08),
            pause_max: rng.random_range(2..5),
            via_prob: 0.5,
            vary: 1.0,
        }
    }
}

/// Precise (contact) motions run at this share of the style's gain: faster corrections there
/// push blocks out of the fingers (measured on the rotation skills).
const PRECISE_GAIN: f64 = 0.68;
/// Share of the motion's speed below which the proportional command does not fall.
const MIN_SPEED: f64 = 0.2;
/// A pass-through motion has arrived this close to its via-point (m).
const VIA_TOL: f64 = 0.04;
/// Steps over which a motion's speed limit ramps up from a quarter to full (a smooth start).
const RAMP_STEPS: f64 = 6.0;
/// OU correlation per step (≈ 7-step correlation time at 30 Hz).
const OU_THETA: f64 = 0.86;
/// The OU noise never exceeds this many action units.
const NOISE_BOUND: f64 = 0.35;
/// A precise motion stalled (the TCP moving less than `STALL_STEP` m per step for `STALL_STEPS`
/// steps) within `STALL_TOL` m of its goal counts as arrived.
const STALL_STEP: f64 = 0.0005;
const STALL_STEPS: usize = 5;
const STALL_TOL: f64 = 0.015;
/// The controller's target may lead the measured TCP by at most this much (m): a hand pressing
/// against something stops pushing harder instead of winding the target up.
const MAX_LEAD: f64 = 0.04;

/// Executes motions with a style.
pub struct Teleop<'r, A: Actuator> {
    pub act: A,
    pub rng: &'r mut ChaCha8Rng,
    pub style: Style,
    scale: (f64, f64),
    ou: [f64; 6],
    /// Gripper yaw ψ of the current motions.
    pub(super) psi: f64,
    /// Forward tilt of the gripper about world x (rad): the fingers point toward +y.
    pub(super) tilt: f64,
    pub(super) grip: f64,
    /// Where the hand holds while it is not travelling (the last waypoint).
    hold_at: Vec3,
    /// Control steps taken so far.
    pub steps: usize,
    /// Why the last motion did not arrive (target, where the TCP got stuck).
    pub last_failure: Option<String>,
}

impl<'r, A: Actuator> Teleop<'r, A> {
    pub fn new(act: A, rng: &'r mut ChaCha8Rng, style: Style, scale: (f64, f64)) -> Teleop<'r, A> {
        let (_, e) = act.env().target_pose();
        let grip = act.env().robot_obs()[14];
        let (tcp, _) = act.env().tcp_pose_rot();
        Teleop {
            act,
            rng,
            style,
            scale,
            ou: [0.0; 6],
            psi: e[2],
            tilt: 0.0,
            grip,
            hold_at: tcp,
            steps: 0,
            last_failure: None,
        }
    }

    pub fn env(&self) -> &Env {
        self.act.env()
    }

    /// A per-attempt offset uniform in ±`half` (scaled by the style's `vary`; 0 for the exact style).
    pub(super) fn jit(&mut self, half: f64) -> f64 {
        let h = half * self.style.vary;
        if h > 0.0 { self.rng.random_range(-h..h) } else { 0.0 }
    }

    /// The measured TCP position and CALVIN Euler orientation.
    fn measured(&self) -> (Vec3, Vec3) {
        let (p, r) = self.env().tcp_pose_rot();
        (p, math::mat_to_euler(&r))
    }

    /// One OU step of the operator's noise, scaled for free space (1) or contact (`contact_noise`).
    fn noise(&mut self, contact: bool) -> [f64; 6] {
        let sigma = self.style.noise * if contact { self.style.contact_noise } else { 1.0 };
        if sigma <= 0.0 {
            return [0.0; 6];
        }
        let k = sigma * (1.0 - OU_THETA * OU_THETA).sqrt();
        for n in &mut self.ou {
            // A sum of two uniforms: a bounded, bell-shaped innovation of unit variance.
            let xi = (self.rng.random_range(-1.0..1.0) + self.rng.random_range(-1.0..1.0f64)) * 1.2247;
            *n = (OU_THETA * *n + k * xi).clamp(-NOISE_BOUND, NOISE_BOUND);
        }
        self.ou
    }

    /// The clean proportional command toward (`pos`, `euler`), saturated at `speed` (the
    /// position part as a vector, so the hand moves in straight lines; the orientation per axis),
    /// and limited so that the controller's target leads the measured TCP by at most `MAX_LEAD`.
    fn command(&self, pos: Vec3, euler: Vec3, speed: f64, precise: bool) -> [f64; 7] {
        let (p, e) = self.measured();
        let (sp, so) = self.scale;
        let g = self.style.gain * if precise { PRECISE_GAIN } else { 1.0 };
        let mut c = [0.0; 7];
        let mut v = [0.0; 3];
        for k in 0..3 {
            v[k] = g * (pos[k] - p[k]) / sp;
        }
        // Saturated at `speed`; in free space never slower than `MIN_SPEED` of it until arrival (a
        // person approaches the goal at a finite speed instead of creeping in).
        let n = math::norm(v);
        let floor = if precise { 0.0 } else { MIN_SPEED * speed };
        let s = if n > speed {
            speed / n
        } else if n > 1e-9 && n < floor {
            floor / n
        } else {
            1.0
        };
        for k in 0..3 {
            c[k] = v[k] * s;
            c[k + 3] = (g * math::wrap_to_pi(euler[k] - e[k]) / so).clamp(-speed, speed);
        }
        // Anti-windup: the new target stays within MAX_LEAD of the measured TCP.
        let (tp, _) = self.env().target_pose();
        let next: Vec3 = std::array::from_fn(|k| tp[k] + c[k] * sp);
        let lead = math::sub(next, p);
        let l = math::norm(lead);
        if l > MAX_LEAD {
            let capped = math::add(p, math::scale(lead, MAX_LEAD / l));
            for k in 0..3 {
                c[k] = (capped[k] - tp[k]) / sp;
            }
        }
        c[6] = self.grip;
        c
    }

    /// The speed limit of step `t` of a motion at `speed`: ramping up from a quarter of it over
    /// `RAMP_STEPS` (a smooth start).
    fn ramp(speed: f64, t: usize) -> f64 {
        (0.25 + t as f64 / RAMP_STEPS).min(1.0) * speed
    }

    /// Executes the clean command `c` with the operator's noise added.
    fn step_with_noise(&mut self, c: [f64; 7], contact: bool) -> Result<(), SimError> {
        let n = self.noise(contact);
        let mut a = c;
        for k in 0..6 {
            a[k] = (c[k] + n[k]).clamp(-1.0, 1.0);
        }
        let clean: [f64; 7] = std::array::from_fn(|k| if k < 6 { c[k].clamp(-1.0, 1.0) } else { c[6] });
        self.steps += 1;
        self.act.act(&a, &clean)
    }

    /// Moves the TCP to `pos` (gripper down at yaw ψ, tilted by the current tilt). `precise`
    /// motions are contact or approach phases: nominal `speed` (with the style's timing jitter),
    /// tight tolerance and contact-level noise; free-space motions scale `speed` by the style's.
    /// Returns false when the arm did not arrive in time (something is in the way).
    pub(super) fn go(&mut self, pos: Vec3, precise: bool, speed: f64) -> Result<bool, SimError> {
        let euler = gripper_euler(self.psi, self.tilt);
        let jitter = if self.style.timing > 0.0 { self.rng.random_range(-1.0..1.0) * self.style.timing } else { 0.0 };
        let speed = if precise { speed * (1.0 + jitter) } else { speed * self.style.speed }.clamp(0.05, 1.0);
        let (p0, e0) = self.measured();
        let dist = math::norm(math::sub(pos, p0));
        let turn = (0..3).map(|k| math::wrap_to_pi(euler[k] - e0[k]).abs()).fold(0.0, f64::max);
        let travel = (dist / (self.scale.0 * speed)).max(turn / (self.scale.1 * speed));
        let budget = 50 + (2.5 * travel) as usize + (3.0 / self.style.gain) as usize;
        let (tol, tol_o) = if precise { (0.006, 0.03) } else { (0.02, 0.06) };
        self.hold_at = pos;
        // A hand blocked close to its goal (pressing into a contact) has arrived: a person stops
        // pushing there rather than pressing on.
        let mut still = 0usize;
        let mut last = p0;
        for t in 0..budget {
            let (p, e) = self.measured();
            let err_o = (0..3).map(|k| math::wrap_to_pi(euler[k] - e[k]).abs()).fold(0.0, f64::max);
            let err = math::norm(math::sub(pos, p));
            still = if math::norm(math::sub(p, last)) < STALL_STEP { still + 1 } else { 0 };
            last = p;
            if (err < tol || (precise && err < STALL_TOL && still >= STALL_STEPS)) && err_o < tol_o {
                return Ok(true);
            }
            let c = self.command(pos, euler, Self::ramp(speed, t), precise);
            self.step_with_noise(c, precise)?;
        }
        let (tcp, _) = self.measured();
        self.last_failure = Some(format!("go {pos:.3?} stuck at {tcp:.3?}"));
        Ok(false)
    }

    /// `steps` control steps holding the current waypoint (the hand keeps correcting, with
    /// contact-level noise).
    fn hover(&mut self, steps: usize) -> Result<(), SimError> {
        let euler = gripper_euler(self.psi, self.tilt);
        for _ in 0..steps {
            let c = self.command(self.hold_at, euler, 0.5, true);
            self.step_with_noise(c, true)?;
        }
        Ok(())
    }

    /// Sets the gripper and waits until it has moved, the arm still holding its waypoint.
    pub(super) fn grip(&mut self, g: f64) -> Result<(), SimError> {
        self.grip = g;
        self.hover(if g < 0.0 { 9 } else { 7 })
    }

    /// A short pause, sometimes.
    pub(super) fn pause(&mut self) -> Result<(), SimError> {
        if self.style.pause_max > 0 && self.rng.random_bool(self.style.pause_prob) {
            let n = self.rng.random_range(1..=self.style.pause_max);
            self.hover(n)?;
        }
        Ok(())
    }

    /// Leaves a shelf or compartment toward the front, then rises toward the transit height (the
    /// rise blends into the next motion: a pass-through, no stop).
    pub fn retreat(&mut self) -> Result<bool, SimError> {
        let (tcp, _) = self.env().tcp_pose_rot();
        let mut ok = true;
        if tcp[1] > Y_CLEAR + 0.02 && tcp[2] < 0.64 {
            ok &= self.go([tcp[0], Y_CLEAR, tcp[2]], true, 0.7)?;
        }
        let (tcp, _) = self.env().tcp_pose_rot();
        let z = self.safe_height([tcp[0], tcp[1]]);
        if tcp[2] < z - 0.03 {
            self.go_via([tcp[0], tcp[1], z], 0.8)?;
        }
        Ok(ok)
    }

    /// The highest transit height the arm reaches above `xy` with the current gripper orientation.
    fn safe_height(&self, xy: [f64; 2]) -> f64 {
        let rot = math::euler_to_mat(gripper_euler(self.psi, self.tilt));
        let kin = self.env().kinematics();
        [0.60, Z_SAFE, 0.55, 0.52, 0.50].into_iter().find(|&z| kin.reachable([xy[0], xy[1], z], &rot)).unwrap_or(0.50)
    }

    /// Free-space move toward above `xy` at the transit height (lower where the arm cannot reach
    /// that high), turning the gripper to ψ on the way; it passes through, the next motion stops.
    pub(super) fn transit(&mut self, xy: [f64; 2], psi: f64) -> Result<bool, SimError> {
        self.transit_tilted(xy, psi, 0.0)
    }

    /// A transit ending with the gripper tilted forward by `tilt`; sometimes through a random
    /// via-point (a curved path, as a person's).
    pub(super) fn transit_tilted(&mut self, xy: [f64; 2], psi: f64, tilt: f64) -> Result<bool, SimError> {
        let ok = self.retreat()?;
        self.psi = psi;
        self.tilt = tilt;
        let z = self.safe_height(xy);
        let (tcp, _) = self.env().tcp_pose_rot();
        let span = math::norm([xy[0] - tcp[0], xy[1] - tcp[1], 0.0]);
        if span > 0.15 && self.style.via_prob > 0.0 && self.rng.random_bool(self.style.via_prob) {
            let f = self.rng.random_range(0.35..0.65);
            let via = [
                tcp[0] + f * (xy[0] - tcp[0]) + self.rng.random_range(-0.05..0.05),
                tcp[1] + f * (xy[1] - tcp[1]) + self.rng.random_range(-0.05..0.05),
                0.5 * (tcp[2] + z) + self.rng.random_range(-0.02..0.04),
            ];
            let rot = math::euler_to_mat(gripper_euler(psi, tilt));
            if self.env().kinematics().reachable(via, &rot) {
                self.go_via(via, 1.0)?;
            }
        }
        // The transit blends into the skill's approach, which stops above the object.
        self.go_via([xy[0], xy[1], z], 1.0)?;
        Ok(ok)
    }

    /// Passes near `via` at `speed` × the style's speed (within `VIA_TOL`, no stop: the motion
    /// blends into the next one).
    fn go_via(&mut self, via: Vec3, speed: f64) -> Result<(), SimError> {
        let euler = gripper_euler(self.psi, self.tilt);
        let speed = speed * self.style.speed;
        for t in 0..80 {
            let (p, _) = self.measured();
            if math::norm(math::sub(via, p)) < VIA_TOL {
                break;
            }
            // Full speed up to the via-point: the proportional taper starts only near the end.
            let c = self.command(via, euler, Self::ramp(speed, t), false);
            self.step_with_noise(c, false)?;
        }
        Ok(())
    }

    /// A few steps of aimless motion at the transit height (play data has idle moments).
    pub fn idle(&mut self) -> Result<(), SimError> {
        self.retreat()?;
        let x = self.rng.random_range(-0.15..0.3);
        let y = self.rng.random_range(-0.3..-0.1);
        let z = self.rng.random_range(0.52..0.65);
        self.go([x, y, z], false, 0.6)?;
        self.pause()
    }
}

/// Height for free-space transit between skills (TCP, m).
pub const Z_SAFE: f64 = 0.58;
/// TCP y well in front of the cabinet (and the door handle), where transits to the shelf end.
pub const Y_CLEAR: f64 = -0.10;

/// CALVIN Euler angles of the gripper pointing down (roll π) at yaw ψ, tilted forward by `tilt`
/// about world x: `R = Rx(tilt) · Rz(ψ) · Rx(π)`.
pub fn gripper_euler(psi: f64, tilt: f64) -> Vec3 {
    let down = math::euler_to_mat([PI, 0.0, psi]);
    if tilt == 0.0 {
        return [PI, 0.0, psi];
    }
    let (s, c) = tilt.sin_cos();
    let rx = [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]];
    let e = math::mat_to_euler(&math::mat_mul(&rx, &down));
    // Keep roll near +π so that the target does not jump by 2π.
    [if e[0] < 0.0 { e[0] + 2.0 * PI } else { e[0] }, e[1], e[2]]
}
