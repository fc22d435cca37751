//! The navigation error state: what it means, how a correction is applied, how an error is
//! measured. The filter, the smoother and the Monte Carlo draws all go through this module, so
//! there is one convention.
//!
//! The error of an estimate `x^` (navigation state) relative to the truth `x` is
//! `dx = x (-) x^ = [dp, dv, psi]`, everything decomposed in the estimate's wander-azimuth frame
//! `L^` (the "computed frame" of the psi-angle formulation, Benson 1975; Groves (2013)
//! section 14.2):
//!
//! - position `dp` [m]: horizontal part the ECEF displacement `r - r^` decomposed in `L^`
//!   (`dp_h = (C_e^l^ (r - r^))_xy`), vertical part the height difference, positive down
//!   (`dp_z = -(h - h^)`);
//! - velocity `dv` [m/s]: the true velocity and the estimate's, both decomposed in `L^`:
//!   `dv = C_e^l^ v_e - v^_l^`;
//! - attitude `psi` [rad]: the rotation from the estimated body to the true body relative to
//!   the Earth, decomposed in `L^`: `C_eb = exp([(C_el^ psi) x]) C^_eb`.
//!
//! [`inject`] is the inverse: the state `x = x^ (+) dx` whose error is `dx`. Horizontal
//! position moves `L` along the ellipsoid by the small angles `dtheta = -K (z x dp)` (`K` the
//! curvature tensor of [`crate::earth::curvature_l`], nonsingular everywhere):
//! `C_el = C_el^ exp([dtheta x])`, `h = h^ - dp_z`. Because the frame has turned by `dtheta`,
//! velocity and attitude are carried into the new `L` with the same rotation:
//! `v_l = exp(-[dtheta x]) (v^_l^ + dv)`, `C_lb = exp(-[dtheta x]) exp([psi x]) C^_lb`.
//! With that, `nav_error(x^, inject(x^, dx)) = dx` exactly in `dv` and `psi`, and to second
//! order in `dp` (chord against arc on the ellipsoid, and the horizontal scale `R + h` changing
//! with `dp_z`). Leaving the rotation out (as an earlier version did) makes the error of a
//! correction first order: `dtheta x v` in velocity and `dtheta` in attitude.
//!
//! IMU and sensor error states are plain additive: `b = b^ + db`.
//!
//! **Reset.** Feeding a correction `c` back changes what the attitude error means: with the
//! estimate turned by `exp([c x])`, the new error `psi'` satisfies `exp([psi' x]) =
//! exp([psi x]) exp(-[c x])`, so to first order in the remaining error `d = psi - c` it is
//! `psi' = (I + [c x] / 2) d` ([`attitude_reset`]; the Baker-Campbell-Hausdorff term, as in
//! the reset step of Sola's error-state Kalman filter, with our left perturbation). The
//! filter maps its covariance with it after every update, and the smoother maps back with
//! its inverse. It matters where a large error meets a large correction: with the 5 deg
//! initial heading sigma of a land vehicle and a 0.5 deg levelling correction, leaving it out
//! leaves a level error of about 0.02 deg that the covariance does not hold (the smoothed
//! level at the start was then 3 sigma off, and the filter took the levelling residual for
//! heading information at rest). The position and velocity parts of the reset (the frame
//! turning by `dtheta`, about 1e-7 rad per metre of correction) are left out.

use nalgebra::{Vector2, Vector3};

use crate::earth::curvature_l;
use crate::frames::{E, L, Vec3};
use crate::rotation::log_so3;
use crate::strapdown::NavState;

/// The navigation part of an error state (true minus estimate, in the estimate's L).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct NavError {
    /// Position error [m] (x, y horizontal in L, z down).
    pub dp: Vector3<f64>,
    /// Velocity error [m/s].
    pub dv: Vector3<f64>,
    /// Attitude error [rad].
    pub psi: Vector3<f64>,
}

impl NavError {
    /// From the three blocks.
    pub fn new(dp: Vector3<f64>, dv: Vector3<f64>, psi: Vector3<f64>) -> Self {
        Self { dp, dv, psi }
    }
    /// The negated error.
    pub fn neg(&self) -> Self {
        Self::new(-self.dp, -self.dv, -self.psi)
    }
    /// As `[dp, dv, psi]`.
    pub fn blocks(&self) -> [Vector3<f64>; 3] {
        [self.dp, self.dv, self.psi]
    }
}

/// The small angles of L that move its origin horizontally by `dp` (x, y in L) [rad]:
/// `dtheta = -K (z x dp)`, zero about z (a wander-azimuth frame does not turn about its
/// vertical relative to E when it moves).
pub fn position_angles(nav: &NavState, dp: &Vector3<f64>) -> Vec3<L> {
    let k = curvature_l(&nav.c_el, nav.h);
    // z x dp = (-dp_y, dp_x, 0).
    let dtheta = -(k * Vector2::new(-dp.y, dp.x));
    Vec3::new(dtheta.x, dtheta.y, 0.0)
}

/// The attitude block of the reset Jacobian after a correction whose attitude part is `c`:
/// `I + [c x] / 2` (see the module documentation).
pub fn attitude_reset(c: &Vector3<f64>) -> nalgebra::Matrix3<f64> {
    nalgebra::Matrix3::identity() + crate::rotation::skew(c) * 0.5
}

/// `x^ (+) dx`: the state whose error relative to `nav` is `dx` (see the module
/// documentation for the equations).
pub fn inject(nav: &NavState, dx: &NavError) -> NavState {
    let dtheta = position_angles(nav, &dx.dp);
    let c_el = nav.c_el.turned_second(&dtheta);
    // L turned by dtheta: components in the new L are exp(-[dtheta x]) times those in the old.
    let back = crate::frames::Rot::<L, L>::identity().turned_first(&-dtheta);
    let v_eb_l = back * (nav.v_eb_l + Vec3::from_vector(dx.dv));
    let c_lb = back * nav.c_lb.turned_first(&Vec3::from_vector(dx.psi));
    NavState {
        t: nav.t,
        c_el,
        h: nav.h - dx.dp.z,
        v_eb_l,
        c_lb,
    }
}

/// `x (-) x^`: the error of the estimate `est` relative to `truth`, as error-state components
/// in `est`'s L (see the module documentation).
pub fn nav_error(est: &NavState, truth: &NavState) -> NavError {
    let c_le = est.c_el.transpose();
    let dp_e: Vec3<E> = truth.position().ecef() - est.position().ecef();
    let mut dp = (c_le * dp_e).into_vector();
    dp.z = -(truth.h - est.h);
    let v_true_e: Vec3<E> = truth.c_el * truth.v_eb_l;
    let dv = (c_le * v_true_e).into_vector() - est.v_eb_l.vector();
    let c_eb_t = truth.c_eb();
    let c_eb_e = est.c_eb();
    let psi_e = log_so3(&(c_eb_t.matrix() * c_eb_e.matrix().transpose()));
    let psi = (c_le * Vec3::<E>::from_vector(psi_e)).into_vector();
    NavError { dp, dv, psi }
}

/// An estimate of `truth` whose error ([`nav_error`]) is `dx` to rounding: [`inject`] with
/// `-dx`, then corrections of the remainder until it is below 1e-12 (relative) or after
/// twenty steps (for Monte Carlo draws, which must start with exactly the drawn error).
pub fn with_error(truth: &NavState, dx: &NavError) -> NavState {
    let mut est = inject(truth, &dx.neg());
    for _ in 0..20 {
        let e = nav_error(&est, truth);
        // Moving the estimate by d changes its error by -d (first order).
        let d = NavError::new(e.dp - dx.dp, e.dv - dx.dv, e.psi - dx.psi);
        if d.dp.norm() < 1e-9 && d.dv.norm() < 1e-12 && d.psi.norm() < 1e-15 {
            break;
        }
        est = inject(&est, &d);
    }
    est
}

/// 1-sigma of position (north, east, down) [m], velocity (NED) [m/s] and roll, pitch, heading
/// [rad] of a state `s` whose navigation error covariance blocks are `p_pos`, `p_vel`, `p_att`
/// (in `s`'s L). The Euler-angle sensitivity to `psi` is taken by central differences.
pub fn nav_sigmas(
    s: &NavState,
    p_pos: &nalgebra::Matrix3<f64>,
    p_vel: &nalgebra::Matrix3<f64>,
    p_att: &nalgebra::Matrix3<f64>,
) -> [f64; 9] {
    use crate::rotation::{Euler, exp_so3};
    let c_nl = *s.c_nl().matrix();
    let pn = c_nl * p_pos * c_nl.transpose();
    let vn = c_nl * p_vel * c_nl.transpose();
    let mut j = nalgebra::Matrix3::zeros();
    let eps = 1e-6;
    for k in 0..3 {
        let mut d = Vector3::zeros();
        d[k] = eps;
        let plus = Euler::from_dcm(&(c_nl * exp_so3(&d) * s.c_lb.matrix()));
        let minus = Euler::from_dcm(&(c_nl * exp_so3(&-d) * s.c_lb.matrix()));
        let diff = |a: f64, b: f64| crate::rotation::wrap_pi(a - b) / (2.0 * eps);
        j[(0, k)] = diff(plus.roll, minus.roll);
        j[(1, k)] = diff(plus.pitch, minus.pitch);
        j[(2, k)] = diff(plus.yaw, minus.yaw);
    }
    let pe = j * p_att * j.transpose();
    [
        pn[(0, 0)].sqrt(),
        pn[(1, 1)].sqrt(),
        pn[(2, 2)].sqrt(),
        vn[(0, 0)].sqrt(),
        vn[(1, 1)].sqrt(),
        vn[(2, 2)].sqrt(),
        pe[(0, 0)].sqrt(),
        pe[(1, 1)].sqrt(),
        pe[(2, 2)].sqrt(),
    ]
}
