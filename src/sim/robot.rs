//! Panda kinematics in plain Rust: forward kinematics of the TCP, its geometric Jacobian and a
//! damped-least-squares IK with a null-space pull to the home posture and joint-limit clipping.
//!
//! The fixed link transforms are read from the compiled MuJoCo model, so this chain is the MJCF's
//! chain by construction (a test checks it against MuJoCo's own `site_xpos`). Solving IK here
//! instead of on a scratch `MjData` keeps the control step allocation-free and cheap (~µs).

use super::math::{self, Mat3, Vec3};
use super::scene::{HOME_JOINTS, Scene};

/// Fixed transform of one arm body relative to its parent (before the joint's rotation about z).
#[derive(Debug, Clone, Copy)]
struct Link {
    pos: Vec3,
    rot: Mat3,
}

/// Forward kinematics result for one joint configuration.
#[derive(Debug, Clone, Copy)]
pub struct Fk {
    /// TCP position (world).
    pub tcp_pos: Vec3,
    /// TCP orientation (world), row-major.
    pub tcp_rot: Mat3,
    /// World position of each joint's origin.
    pub joint_pos: [Vec3; 7],
    /// World direction of each joint's axis.
    pub joint_axis: [Vec3; 7],
}

/// IK settings (from `[sim]` in the config).
#[derive(Debug, Clone, Copy)]
pub struct IkParams {
    pub iterations: usize,
    /// Damping λ of the DLS solve.
    pub damping: f64,
    /// Gain of the null-space pull toward `HOME_JOINTS` per iteration.
    pub null_gain: f64,
}

#[derive(Debug, Clone)]
pub struct Kinematics {
    base_pos: Vec3,
    base_rot: Mat3,
    links: [Link; 7],
    hand: Link,
    tcp_offset: Vec3,
    limits: [(f64, f64); 7],
}

impl Kinematics {
    pub fn from_scene(scene: &Scene) -> Kinematics {
        let m = &scene.model;
        let ids = &scene.ids;
        let link_of = |b: usize| Link { pos: m.body_pos()[b], rot: math::quat_to_mat(m.body_quat()[b]) };
        let base = link_of(ids.base_body);
        let mut links = [Link { pos: [0.0; 3], rot: math::IDENTITY }; 7];
        for (k, l) in links.iter_mut().enumerate() {
            *l = link_of(ids.arm_bodies[k]);
        }
        Kinematics {
            base_pos: base.pos,
            base_rot: base.rot,
            links,
            hand: link_of(ids.hand_body),
            tcp_offset: m.site_pos()[ids.tcp_site],
            limits: ids.arm_limits,
        }
    }

    pub fn limits(&self) -> &[(f64, f64); 7] {
        &self.limits
    }

    pub fn fk(&self, q: &[f64; 7]) -> Fk {
        let mut pos = self.base_pos;
        let mut rot = self.base_rot;
        let mut joint_pos = [[0.0; 3]; 7];
        let mut joint_axis = [[0.0; 3]; 7];
        for k in 0..7 {
            let l = &self.links[k];
            pos = math::add(pos, math::mat_vec(&rot, l.pos));
            rot = math::mat_mul(&rot, &l.rot);
            joint_pos[k] = pos;
            joint_axis[k] = math::column(&rot, 2);
            rot = math::mat_mul(&rot, &math::rot_z(q[k]));
        }
        pos = math::add(pos, math::mat_vec(&rot, self.hand.pos));
        rot = math::mat_mul(&rot, &self.hand.rot);
        let tcp_pos = math::add(pos, math::mat_vec(&rot, self.tcp_offset));
        Fk { tcp_pos, tcp_rot: rot, joint_pos, joint_axis }
    }

    /// Geometric Jacobian of the TCP (rows: linear xyz, angular xyz; columns: joints).
    pub fn jacobian(fk: &Fk) -> [[f64; 7]; 6] {
        let mut j = [[0.0; 7]; 6];
        for k in 0..7 {
            let z = fk.joint_axis[k];
            let lin = math::cross(z, math::sub(fk.tcp_pos, fk.joint_pos[k]));
            for r in 0..3 {
                j[r][k] = lin[r];
                j[r + 3][k] = z[r];
            }
        }
        j
    }

    /// Damped-least-squares IK for a TCP pose, started from `q0`; the result is clipped to the
    /// joint limits after every iteration.
    pub fn solve(&self, q0: &[f64; 7], target_pos: Vec3, target_rot: &Mat3, p: &IkParams) -> [f64; 7] {
        let mut q = *q0;
        let lambda2 = p.damping * p.damping;
        for _ in 0..p.iterations {
            let fk = self.fk(&q);
            let ep = math::sub(target_pos, fk.tcp_pos);
            let er = math::rotation_error(target_rot, &fk.tcp_rot);
            let e = [ep[0], ep[1], ep[2], er[0], er[1], er[2]];
            if math::norm(ep) < 1e-5 && math::norm(er) < 1e-4 {
                break;
            }
            let jac = Self::jacobian(&fk);
            // A = J Jᵀ + λ² I
            let mut a = [[0.0; 6]; 6];
            for r in 0..6 {
                for c in 0..6 {
                    let mut s = 0.0;
                    for k in 0..7 {
                        s += jac[r][k] * jac[c][k];
                    }
                    a[r][c] = s + if r == c { lambda2 } else { 0.0 };
                }
            }
            // Null-space pull: dq_n projected by (I − J⁺J), with J⁺ = Jᵀ A⁻¹.
            let mut dq_n = [0.0; 7];
            for k in 0..7 {
                dq_n[k] = p.null_gain * (HOME_JOINTS[k] - q[k]);
            }
            let mut jdqn = [0.0; 6];
            for r in 0..6 {
                jdqn[r] = (0..7).map(|k| jac[r][k] * dq_n[k]).sum();
            }
            // Solve A y = e − J dq_n; then dq = Jᵀ y + dq_n.
            let mut rhs = [0.0; 6];
            for r in 0..6 {
                rhs[r] = e[r] - jdqn[r];
            }
            let y = solve6(a, rhs);
            for k in 0..7 {
                let mut dq = dq_n[k];
                for r in 0..6 {
                    dq += jac[r][k] * y[r];
                }
                q[k] = (q[k] + dq).clamp(self.limits[k].0, self.limits[k].1);
            }
        }
        q
    }
}

impl Kinematics {
    /// Whether the TCP pose is reachable within the joint limits: IK from the home posture with
    /// many iterations ends within 5 mm and 0.05 rad.
    pub fn reachable(&self, pos: Vec3, rot: &Mat3) -> bool {
        let p = IkParams { iterations: 60, damping: 0.02, null_gain: 0.05 };
        let q = self.solve(&HOME_JOINTS, pos, rot, &p);
        let fk = self.fk(&q);
        math::norm(math::sub(fk.tcp_pos, pos)) < 0.005 && math::norm(math::rotation_error(rot, &fk.tcp_rot)) < 0.05
    }
}

/// Solves a symmetric positive-definite 6×6 system by Gaussian elimination with partial pivoting.
fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> [f64; 6] {
    for col in 0..6 {
        let piv = (col..6).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs())).unwrap_or(col);
        a.swap(col, piv);
        b.swap(col, piv);
        let d = a[col][col];
        if d.abs() < 1e-300 {
            continue;
        }
        for r in (col + 1)..6 {
            let f = a[r][col] / d;
            if f != 0.0 {
                for c in col..6 {
                    a[r][c] -= f * a[col][c];
                }
                b[r] -= f * b[col];
            }
        }
    }
    let mut x = [0.0; 6];
    for r in (0..6).rev() {
        let mut s = b[r];
        for c in (r + 1)..6 {
            s -= a[r][c] * x[c];
        }
        x[r] = if a[r][r].abs() < 1e-300 { 0.0 } else { s / a[r][r] };
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solve6_solves() {
        let mut a = [[0.0; 6]; 6];
        for i in 0..6 {
            for j in 0..6 {
                a[i][j] = if i == j { 4.0 } else { 1.0 / (1.0 + (i + j) as f64) };
            }
        }
        let x_true = [1.0, -2.0, 0.5, 3.0, -1.0, 0.25];
        let mut b = [0.0; 6];
        for i in 0..6 {
            b[i] = (0..6).map(|j| a[i][j] * x_true[j]).sum();
        }
        let x = solve6(a, b);
        for i in 0..6 {
            assert!((x[i] - x_true[i]).abs() < 1e-12);
        }
    }
}
