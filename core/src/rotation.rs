//! Rotations: rotation-vector exponential and logarithm, quaternions, orthonormalisation, and
//! roll/pitch/yaw (for input and output only; nothing inside navigates with Euler angles).
//!
//! Conventions: a rotation matrix `c_ab` maps components in B to components in A
//! (`k_a = c_ab k_b`). `exp_so3(phi)` is the matrix of a frame rotated by the rotation vector
//! `phi` (right-hand rule) relative to the reference frame, i.e. `c_ab = exp([phi x])` when B is
//! A turned by `phi` (Groves (2013) eq. 2.xx, Savage (1998) eq. 7.1.1-1).

use nalgebra::{Matrix3, Vector3};

/// Skew-symmetric cross-product matrix: `skew(a) * b = a x b`.
#[inline]
pub fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// The coefficients `sin(t)/t` and `(1 - cos t)/t^2` of Rodrigues' formula, accurate for all
/// `t >= 0` (Taylor series below 1e-3 rad, half-angle form above).
#[inline]
fn rodrigues_coefficients(t: f64) -> (f64, f64) {
    if t < 1e-3 {
        let t2 = t * t;
        // Truncation error of the series is below t^6/5040 < 2e-22.
        (
            1.0 - t2 / 6.0 * (1.0 - t2 / 20.0),
            0.5 - t2 / 24.0 * (1.0 - t2 / 30.0),
        )
    } else {
        let s = (0.5 * t).sin();
        (t.sin() / t, 2.0 * s * s / (t * t))
    }
}

/// Rotation-vector exponential: the rotation matrix `exp([phi x])` (Rodrigues' formula).
/// Exact for every angle; orthonormal to rounding.
#[inline]
pub fn exp_so3(phi: &Vector3<f64>) -> Matrix3<f64> {
    let t = phi.norm();
    let (a, b) = rodrigues_coefficients(t);
    let k = skew(phi);
    Matrix3::identity() + k * a + k * k * b
}

/// Rotation-vector logarithm: the rotation vector `phi` with `|phi| <= pi` such that
/// `exp_so3(phi) = c`. Computed via the quaternion (Shepperd's method), which keeps full
/// precision near 0 and near pi (where `acos` of the trace loses half the digits).
#[inline]
pub fn log_so3(c: &Matrix3<f64>) -> Vector3<f64> {
    Quaternion::from_dcm(c).to_rotation_vector()
}

/// Largest element of `c^T c - I` (0 for an exact rotation).
pub fn orthonormality_error(c: &Matrix3<f64>) -> f64 {
    (c.transpose() * c - Matrix3::identity()).amax()
}

/// The orthonormal matrix nearest to `c` (its polar factor), by Newton iterations
/// `X <- (X + X^-T)/2` that converge quadratically; intended for drift control of matrices that
/// are already nearly orthonormal. Returns the input unchanged if it is singular.
pub fn orthonormalize(c: &Matrix3<f64>) -> Matrix3<f64> {
    let mut x = *c;
    for _ in 0..8 {
        let err = orthonormality_error(&x);
        if err < 1e-15 {
            break;
        }
        if err < 1e-6 {
            // Newton-Schulz step: X (3I - X^T X)/2, cheaper and exact to second order.
            x = x * (Matrix3::identity() * 3.0 - x.transpose() * x) * 0.5;
        } else {
            match x.try_inverse() {
                Some(inv) => x = (x + inv.transpose()) * 0.5,
                None => return *c,
            }
        }
    }
    x
}

/// A unit quaternion `q = w + x i + y j + z k` representing the same rotation as `c_ab`
/// (Hamilton convention: `q_ab * v_b * q_ab^* = v_a`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quaternion {
    /// Scalar part.
    pub w: f64,
    /// Vector part, i.
    pub x: f64,
    /// Vector part, j.
    pub y: f64,
    /// Vector part, k.
    pub z: f64,
}

impl Quaternion {
    /// The identity rotation.
    pub const IDENTITY: Quaternion = Quaternion {
        w: 1.0,
        x: 0.0,
        y: 0.0,
        z: 0.0,
    };

    /// Quaternion of the rotation vector `phi` (exact for every angle).
    pub fn from_rotation_vector(phi: &Vector3<f64>) -> Self {
        let t = phi.norm();
        let half = 0.5 * t;
        // sin(t/2)/t with a series for small t.
        let k = if t < 1e-4 {
            0.5 - t * t / 48.0
        } else {
            half.sin() / t
        };
        Self {
            w: half.cos(),
            x: phi.x * k,
            y: phi.y * k,
            z: phi.z * k,
        }
    }

    /// Rotation vector with `|phi| <= pi` (the sign of `w` is chosen non-negative first).
    pub fn to_rotation_vector(&self) -> Vector3<f64> {
        let (w, v) = if self.w < 0.0 {
            (-self.w, Vector3::new(-self.x, -self.y, -self.z))
        } else {
            (self.w, Vector3::new(self.x, self.y, self.z))
        };
        let s = v.norm();
        if s < 1e-300 {
            return Vector3::zeros();
        }
        // angle = 2 atan2(|v|, w): well conditioned near 0 and near pi.
        let angle = 2.0 * s.atan2(w);
        // For small angles angle/s -> 2/w; computing it directly is accurate as both are exact.
        v * (angle / s)
    }

    /// Quaternion from a rotation matrix by Shepperd's method (largest-pivot branch), which
    /// is accurate for every rotation. The input is assumed orthonormal.
    pub fn from_dcm(c: &Matrix3<f64>) -> Self {
        let tr = c[(0, 0)] + c[(1, 1)] + c[(2, 2)];
        let q = if tr >= c[(0, 0)] && tr >= c[(1, 1)] && tr >= c[(2, 2)] {
            let s = (1.0 + tr).sqrt() * 2.0; // 4w
            Self {
                w: 0.25 * s,
                x: (c[(2, 1)] - c[(1, 2)]) / s,
                y: (c[(0, 2)] - c[(2, 0)]) / s,
                z: (c[(1, 0)] - c[(0, 1)]) / s,
            }
        } else if c[(0, 0)] >= c[(1, 1)] && c[(0, 0)] >= c[(2, 2)] {
            let s = (1.0 + c[(0, 0)] - c[(1, 1)] - c[(2, 2)]).sqrt() * 2.0; // 4x
            Self {
                w: (c[(2, 1)] - c[(1, 2)]) / s,
                x: 0.25 * s,
                y: (c[(0, 1)] + c[(1, 0)]) / s,
                z: (c[(0, 2)] + c[(2, 0)]) / s,
            }
        } else if c[(1, 1)] >= c[(2, 2)] {
            let s = (1.0 + c[(1, 1)] - c[(0, 0)] - c[(2, 2)]).sqrt() * 2.0; // 4y
            Self {
                w: (c[(0, 2)] - c[(2, 0)]) / s,
                x: (c[(0, 1)] + c[(1, 0)]) / s,
                y: 0.25 * s,
                z: (c[(1, 2)] + c[(2, 1)]) / s,
            }
        } else {
            let s = (1.0 + c[(2, 2)] - c[(0, 0)] - c[(1, 1)]).sqrt() * 2.0; // 4z
            Self {
                w: (c[(1, 0)] - c[(0, 1)]) / s,
                x: (c[(0, 2)] + c[(2, 0)]) / s,
                y: (c[(1, 2)] + c[(2, 1)]) / s,
                z: 0.25 * s,
            }
        };
        q.normalized()
    }

    /// The rotation matrix of this (normalised) quaternion.
    pub fn to_dcm(&self) -> Matrix3<f64> {
        let Self { w, x, y, z } = self.normalized();
        Matrix3::new(
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        )
    }

    /// Hamilton product `self * rhs` (`q_ab * q_bc = q_ac`).
    pub fn mul(&self, r: &Quaternion) -> Quaternion {
        Quaternion {
            w: self.w * r.w - self.x * r.x - self.y * r.y - self.z * r.z,
            x: self.w * r.x + self.x * r.w + self.y * r.z - self.z * r.y,
            y: self.w * r.y - self.x * r.z + self.y * r.w + self.z * r.x,
            z: self.w * r.z + self.x * r.y - self.y * r.x + self.z * r.w,
        }
    }

    /// Conjugate (the inverse rotation for a unit quaternion).
    pub fn conjugate(&self) -> Quaternion {
        Quaternion {
            w: self.w,
            x: -self.x,
            y: -self.y,
            z: -self.z,
        }
    }

    /// Norm.
    pub fn norm(&self) -> f64 {
        (self.w * self.w + self.x * self.x + self.y * self.y + self.z * self.z).sqrt()
    }

    /// Unit-norm copy.
    pub fn normalized(&self) -> Quaternion {
        let n = self.norm();
        Quaternion {
            w: self.w / n,
            x: self.x / n,
            y: self.y / n,
            z: self.z / n,
        }
    }
}

/// Roll, pitch and yaw [rad] (z-y-x Euler angles, aerospace convention).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Euler {
    /// Rotation about body x [rad].
    pub roll: f64,
    /// Rotation about the intermediate y axis [rad], in [-pi/2, pi/2].
    pub pitch: f64,
    /// Rotation about the reference z axis [rad], in (-pi, pi].
    pub yaw: f64,
}

impl Euler {
    /// Angles given in degrees.
    pub fn from_deg(roll_deg: f64, pitch_deg: f64, yaw_deg: f64) -> Self {
        Self {
            roll: roll_deg.to_radians(),
            pitch: pitch_deg.to_radians(),
            yaw: yaw_deg.to_radians(),
        }
    }

    /// `c_ab = Rz(yaw) Ry(pitch) Rx(roll)`: the rotation from body B to the reference A
    /// (Gade's `zyx2R`).
    pub fn to_dcm(&self) -> Matrix3<f64> {
        let (sr, cr) = self.roll.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        let (sy, cy) = self.yaw.sin_cos();
        Matrix3::new(
            cy * cp,
            cy * sp * sr - sy * cr,
            cy * sp * cr + sy * sr,
            sy * cp,
            sy * sp * sr + cy * cr,
            sy * sp * cr - cy * sr,
            -sp,
            cp * sr,
            cp * cr,
        )
    }

    /// Angles of `c_ab` (inverse of [`Euler::to_dcm`]); at pitch = +-90 deg roll and yaw are not
    /// separable and yaw absorbs their combination.
    pub fn from_dcm(c: &Matrix3<f64>) -> Self {
        let pitch = (-c[(2, 0)]).atan2(c[(2, 1)].hypot(c[(2, 2)]));
        if c[(2, 1)].hypot(c[(2, 2)]) < 1e-12 {
            // Gimbal lock: put the whole rotation about z into yaw.
            return Self {
                roll: 0.0,
                pitch,
                yaw: (-c[(0, 1)]).atan2(c[(1, 1)]),
            };
        }
        Self {
            roll: c[(2, 1)].atan2(c[(2, 2)]),
            pitch,
            yaw: c[(1, 0)].atan2(c[(0, 0)]),
        }
    }
}

/// Rotation matrix about z by `angle` [rad] (frame rotation: `c_ab` of B turned by `angle`
/// about the common z axis).
pub fn rot_z(angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Wrap an angle to (-pi, pi].
pub fn wrap_pi(a: f64) -> f64 {
    let two_pi = 2.0 * core::f64::consts::PI;
    let r = a.rem_euclid(two_pi);
    if r > core::f64::consts::PI {
        r - two_pi
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn vec3(max: f64) -> impl Strategy<Value = Vector3<f64>> {
        (-max..max, -max..max, -max..max).prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }

    /// Rotation vectors of every size: tiny, ordinary, and within 1e-9 of pi.
    fn rotation_vector() -> impl Strategy<Value = Vector3<f64>> {
        (
            vec3(1.0),
            prop_oneof![
                Just(0.0),
                1e-12..1e-6f64,
                1e-6..1e-2f64,
                1e-2..3.0f64,
                (std::f64::consts::PI - 1e-6)..(std::f64::consts::PI - 1e-12)
            ],
        )
            .prop_filter("axis", |(a, _)| a.norm() > 1e-3)
            .prop_map(|(a, t)| a.normalize() * t)
    }

    proptest! {
        #[test]
        fn exp_is_orthonormal_and_log_inverts_it(phi in rotation_vector()) {
            let c = exp_so3(&phi);
            prop_assert!(orthonormality_error(&c) < 1e-12);
            prop_assert!((c.determinant() - 1.0).abs() < 1e-12);
            let back = log_so3(&c);
            // Absolute accuracy of the angle; near pi the axis sign may flip (phi ~ -phi).
            let diff = if phi.norm() > 3.0 {
                (back - phi).norm().min((back + phi).norm())
            } else {
                (back - phi).norm()
            };
            prop_assert!(diff < 1e-9, "phi {phi:?} back {back:?}");
        }

        #[test]
        fn quaternion_round_trip(phi in rotation_vector()) {
            let q = Quaternion::from_rotation_vector(&phi);
            let c = q.to_dcm();
            prop_assert!(orthonormality_error(&c) < 1e-12);
            prop_assert!((c - exp_so3(&phi)).amax() < 1e-12);
            let q2 = Quaternion::from_dcm(&c);
            // Same rotation: q2 = +-q.
            let d = (q2.w - q.w).abs().max((q2.x - q.x).abs()).max((q2.y - q.y).abs()).max((q2.z - q.z).abs());
            let e = (q2.w + q.w).abs().max((q2.x + q.x).abs()).max((q2.y + q.y).abs()).max((q2.z + q.z).abs());
            prop_assert!(d.min(e) < 1e-12);
        }

        #[test]
        fn quaternion_product_matches_matrix_product(a in rotation_vector(), b in rotation_vector()) {
            let qa = Quaternion::from_rotation_vector(&a);
            let qb = Quaternion::from_rotation_vector(&b);
            let c = qa.mul(&qb).to_dcm();
            prop_assert!((c - exp_so3(&a) * exp_so3(&b)).amax() < 1e-12);
            prop_assert!((qa.mul(&qa.conjugate()).w - 1.0).abs() < 1e-12);
        }

        #[test]
        fn euler_round_trip(roll in -3.1f64..3.1, pitch in -1.5f64..1.5, yaw in -3.1f64..3.1) {
            let e = Euler { roll, pitch, yaw };
            let c = e.to_dcm();
            prop_assert!(orthonormality_error(&c) < 1e-12);
            let back = Euler::from_dcm(&c);
            prop_assert!((back.to_dcm() - c).amax() < 1e-12);
            if pitch.abs() < 1.49 {
                prop_assert!((back.roll - roll).abs() < 1e-10 && (back.pitch - pitch).abs() < 1e-10 && (back.yaw - yaw).abs() < 1e-10);
            }
        }

        #[test]
        fn orthonormalize_repairs_drift(phi in rotation_vector(), noise in vec3(1e-4)) {
            let c = exp_so3(&phi) + skew(&noise) * 0.3 + Matrix3::from_diagonal(&noise);
            let r = orthonormalize(&c);
            prop_assert!(orthonormality_error(&r) < 1e-12);
            prop_assert!((r.determinant() - 1.0).abs() < 1e-12);
            // Polar factor stays close to the input.
            prop_assert!((r - c).amax() < 1e-3);
        }
    }

    #[test]
    fn log_near_pi_keeps_full_precision() {
        for &t in &[
            std::f64::consts::PI,
            std::f64::consts::PI - 1e-10,
            std::f64::consts::PI - 1e-7,
        ] {
            let axis = Vector3::new(1.0, -2.0, 0.5).normalize();
            let back = log_so3(&exp_so3(&(axis * t)));
            assert!(
                (back.norm() - t).abs() < 1e-12,
                "angle {t}: {}",
                back.norm()
            );
            assert!(back.normalize().cross(&axis).norm() < 1e-7);
        }
    }

    #[test]
    fn tiny_rotations_are_exact() {
        let phi = Vector3::new(1e-10, -2e-10, 3e-10);
        let back = log_so3(&exp_so3(&phi));
        assert!((back - phi).norm() < 1e-22);
    }
}
