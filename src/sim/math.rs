//! Small rigid-body helpers on plain arrays: rotation matrices (row-major 3×3), quaternions
//! (MuJoCo order w, x, y, z) and CALVIN's Euler convention (extrinsic XYZ roll/pitch/yaw, i.e.
//! `R = Rz(yaw) · Ry(pitch) · Rx(roll)`, the same as PyBullet's `getEulerFromQuaternion` and
//! scipy's `as_euler("xyz")`).

pub type Vec3 = [f64; 3];
/// Row-major 3×3 rotation matrix.
pub type Mat3 = [[f64; 3]; 3];
/// Unit quaternion, MuJoCo order (w, x, y, z).
pub type Quat = [f64; 4];

pub const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

pub fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}

pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    out
}

pub fn mat_vec(a: &Mat3, v: Vec3) -> Vec3 {
    [dot(a[0], v), dot(a[1], v), dot(a[2], v)]
}

pub fn transpose(a: &Mat3) -> Mat3 {
    [[a[0][0], a[1][0], a[2][0]], [a[0][1], a[1][1], a[2][1]], [a[0][2], a[1][2], a[2][2]]]
}

/// Column `j` of a matrix (the world direction of the frame's j-th axis).
pub fn column(a: &Mat3, j: usize) -> Vec3 {
    [a[0][j], a[1][j], a[2][j]]
}

/// Matrix from a flat row-major slice of 9 (MuJoCo's `xmat` layout).
pub fn mat_from_slice(m: &[f64]) -> Mat3 {
    [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]]
}

pub fn quat_to_mat(q: Quat) -> Mat3 {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let (w, x, y, z) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

pub fn mat_to_quat(m: &Mat3) -> Quat {
    let tr = m[0][0] + m[1][1] + m[2][2];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s]
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
        [(m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s]
    } else if m[1][1] > m[2][2] {
        let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
        [(m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s]
    } else {
        let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
        [(m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s]
    };
    if q[0] < 0.0 { [-q[0], -q[1], -q[2], -q[3]] } else { q }
}

/// Rotation about the z axis by `angle` (a revolute joint's motion in its own frame).
pub fn rot_z(angle: f64) -> Mat3 {
    let (s, c) = angle.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// CALVIN/PyBullet Euler angles (extrinsic XYZ) → rotation matrix `Rz(e2)·Ry(e1)·Rx(e0)`.
pub fn euler_to_mat(e: Vec3) -> Mat3 {
    let (sr, cr) = e[0].sin_cos();
    let (sp, cp) = e[1].sin_cos();
    let (sy, cy) = e[2].sin_cos();
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
}

/// Rotation matrix → CALVIN/PyBullet Euler angles (extrinsic XYZ), each in (-π, π].
pub fn mat_to_euler(m: &Mat3) -> Vec3 {
    let sp = (-m[2][0]).clamp(-1.0, 1.0);
    let pitch = sp.asin();
    if sp.abs() < 1.0 - 1e-9 {
        [m[2][1].atan2(m[2][2]), pitch, m[1][0].atan2(m[0][0])]
    } else {
        // Gimbal lock: put everything into roll.
        [(-m[1][2]).atan2(m[1][1]), pitch, 0.0]
    }
}

pub fn quat_to_euler(q: Quat) -> Vec3 {
    mat_to_euler(&quat_to_mat(q))
}

pub fn euler_to_quat(e: Vec3) -> Quat {
    mat_to_quat(&euler_to_mat(e))
}

/// Rotation vector (axis · angle, world frame) that takes orientation `from` to orientation `to`:
/// the log map of `to · fromᵀ`.
pub fn rotation_error(to: &Mat3, from: &Mat3) -> Vec3 {
    let r = mat_mul(to, &transpose(from));
    let cos = ((r[0][0] + r[1][1] + r[2][2] - 1.0) * 0.5).clamp(-1.0, 1.0);
    let angle = cos.acos();
    let v = [r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]];
    if angle < 1e-9 {
        scale(v, 0.5)
    } else if angle > std::f64::consts::PI - 1e-6 {
        // Near π the antisymmetric part vanishes: take the axis from the symmetric part.
        let d = [r[0][0], r[1][1], r[2][2]];
        let i = (0..3).max_by(|&a, &b| d[a].total_cmp(&d[b])).unwrap_or(0);
        let mut axis = [0.0; 3];
        axis[i] = ((d[i] + 1.0) * 0.5).max(0.0).sqrt();
        for j in 0..3 {
            if j != i {
                axis[j] = (r[i][j] + r[j][i]) / (4.0 * axis[i]);
            }
        }
        scale(axis, angle / norm(axis))
    } else {
        scale(v, angle / (2.0 * angle.sin()))
    }
}

/// Wraps an angle to (-π, π].
pub fn wrap_to_pi(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    let mut x = (a + std::f64::consts::PI) % two_pi;
    if x <= 0.0 {
        x += two_pi;
    }
    x - std::f64::consts::PI
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_round_trip() {
        for e in [[0.3, -0.4, 1.2], [3.09, -0.029, 1.5], [-2.0, 1.2, -3.0]] {
            let back = mat_to_euler(&euler_to_mat(e));
            for k in 0..3 {
                assert!((wrap_to_pi(back[k] - e[k])).abs() < 1e-9, "{e:?} -> {back:?}");
            }
            let q = euler_to_quat(e);
            let back = quat_to_euler(q);
            for k in 0..3 {
                assert!((wrap_to_pi(back[k] - e[k])).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn rotation_error_is_axis_angle() {
        let a = euler_to_mat([0.1, 0.2, 0.3]);
        let delta = euler_to_mat([0.0, 0.0, 0.25]);
        let b = mat_mul(&delta, &a);
        let w = rotation_error(&b, &a);
        assert!((w[2] - 0.25).abs() < 1e-9 && w[0].abs() < 1e-9 && w[1].abs() < 1e-9, "{w:?}");
        let flip = mat_mul(&euler_to_mat([std::f64::consts::PI, 0.0, 0.0]), &a);
        assert!((norm(rotation_error(&flip, &a)) - std::f64::consts::PI).abs() < 1e-6);
    }

    #[test]
    fn wrap() {
        assert!((wrap_to_pi(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_to_pi(-0.5) + 0.5).abs() < 1e-12);
    }
}
