//! Closed-form reference motions with exact IMU increments, for checking the navigation
//! equations (and the `aidnav strapdown-check` command).
//!
//! Each motion has constant angular rate and constant specific force in B, so the IMU
//! increments are exactly `omega_ib_b dt` and `f_ib_b dt`, and the true position and attitude
//! are known in closed form at every time.

use crate::earth::{Ellipsoid, OMEGA_IE, gravity_e, normal_gravity};
use crate::frames::{B, E, N, Rot, Vec3};
use crate::nvector::{Position, PositionError, c_en_from_n, great_circle_angle, n_from_lat_lon};
use crate::rotation::Euler;
use crate::strapdown::{ImuIncrement, NavState};

/// A reference motion: initial state, constant IMU rates, and the truth as a function of time.
#[derive(Clone, Copy, Debug)]
pub struct AnalyticMotion {
    /// The initial navigation state (exact).
    pub initial: NavState,
    /// Angular rate of B relative to I, decomposed in B [rad/s] (constant).
    pub omega_ib_b: Vec3<B>,
    /// Specific force, decomposed in B [m/s^2] (constant).
    pub f_ib_b: Vec3<B>,
    kind: Kind,
}

#[derive(Clone, Copy, Debug)]
enum Kind {
    Stationary,
    EastAlongEquator { lon0: f64, v: f64, c_nb: Rot<N, B> },
}

/// Errors of a navigation state against the truth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavErrors {
    /// Horizontal position error [m] (great-circle angle times the distance from the centre).
    pub horizontal_m: f64,
    /// Height error [m] (absolute).
    pub vertical_m: f64,
    /// Attitude error [rad]: angle of `c_eb_true^T c_eb` (independent of the wander angle).
    pub attitude_rad: f64,
}

impl AnalyticMotion {
    /// A vehicle at rest on the Earth: the body turns with the Earth,
    /// `omega_ib_b = c_be omega_ie_e`, and feels `f_ib_b = -c_be g_e` (normal gravity contains
    /// the centrifugal term). Works exactly at the poles.
    pub fn stationary(
        lat: f64,
        lon: f64,
        h: f64,
        euler_nb: Euler,
        wander: f64,
    ) -> Result<Self, PositionError> {
        let pos = Position::from_lat_lon(lat, lon, h)?;
        let initial = NavState::new(0.0, pos, Vec3::zeros(), euler_nb, wander);
        let c_be = initial.c_eb().transpose();
        Ok(Self {
            initial,
            omega_ib_b: c_be * Vec3::<E>::new(0.0, 0.0, OMEGA_IE),
            f_ib_b: c_be * -gravity_e(&pos.n_eb_e, h),
            kind: Kind::Stationary,
        })
    }

    /// Constant speed `v` [m/s] east along the equator at height 0, body fixed in N.
    ///
    /// In N at the equator `omega_ie_n = [Omega, 0, 0]` and `omega_en_n = [v/a, 0, 0]`
    /// (R_E = a, tan lat = 0), so N turns about its north axis at the constant rate
    /// `Omega + v/a`; hence `omega_ib_b = c_bn [Omega + v/a, 0, 0]` and, from
    /// `0 = c_nb f + g - (2 omega_ie + omega_en) x v`,
    /// `f_ib_b = c_bn [0, 0, (2 Omega + v/a) v - gamma_e]`. Truth: longitude `lon0 + v t / a`,
    /// latitude 0, height 0, attitude `c_en(t) c_nb`.
    pub fn east_along_equator(
        lon0: f64,
        v: f64,
        euler_nb: Euler,
        wander: f64,
    ) -> Result<Self, PositionError> {
        let a = Ellipsoid::WGS84.a;
        let pos = Position::from_lat_lon(0.0, lon0, 0.0)?;
        let initial = NavState::new(0.0, pos, Vec3::<N>::new(0.0, v, 0.0), euler_nb, wander);
        let c_nb: Rot<N, B> = Rot::from_matrix_unchecked(euler_nb.to_dcm());
        let gamma = normal_gravity(0.0, 0.0);
        Ok(Self {
            initial,
            omega_ib_b: c_nb.transpose() * Vec3::<N>::new(OMEGA_IE + v / a, 0.0, 0.0),
            f_ib_b: c_nb.transpose()
                * Vec3::<N>::new(0.0, 0.0, (2.0 * OMEGA_IE + v / a) * v - gamma),
            kind: Kind::EastAlongEquator { lon0, v, c_nb },
        })
    }

    /// The exact IMU increment over `dt` [s].
    pub fn increment(&self, dt: f64) -> ImuIncrement {
        ImuIncrement {
            dtheta_ib_b: self.omega_ib_b * dt,
            dv_ib_b: self.f_ib_b * dt,
            dt,
        }
    }

    /// True position and attitude `c_eb` at time `t` [s].
    pub fn truth(&self, t: f64) -> (Position, Rot<E, B>) {
        match self.kind {
            Kind::Stationary => (self.initial.position(), self.initial.c_eb()),
            Kind::EastAlongEquator { lon0, v, c_nb } => {
                let n = n_from_lat_lon(0.0, lon0 + v * t / Ellipsoid::WGS84.a);
                (Position { n_eb_e: n, h: 0.0 }, c_en_from_n(&n) * c_nb)
            }
        }
    }

    /// Errors of `state` against the truth at `state.t`.
    pub fn errors(&self, state: &NavState) -> NavErrors {
        let (pos, c_eb) = self.truth(state.t);
        let est = state.position();
        NavErrors {
            horizontal_m: great_circle_angle(&est.n_eb_e, &pos.n_eb_e) * pos.ecef().norm(),
            vertical_m: (est.h - pos.h).abs(),
            attitude_rad: state.c_eb().angle_to(&c_eb),
        }
    }
}
