//! Strapdown navigation equations in the wander-azimuth frame L (NavLab paper section 3.1;
//! Savage (1998) "Strapdown inertial navigation integration algorithm design", parts 1 and 2;
//! Groves (2013) section 5.5).
//!
//! State: position as `c_el` (nonsingular: no latitude or longitude) and height, ground
//! velocity `v_eb_l`, attitude `c_lb`. Input: IMU increments `dtheta_ib_b`, `dv_ib_b` over `dt`.
//!
//! One step, from t_{k-1} to t_k:
//! - coning: `alpha = dtheta_k + (dtheta_{k-1} x dtheta_k)/12` (two-sample, Savage eq. 7.1.1.1-11);
//! - sculling: `dv_b = dv_k + (alpha x dv_k)/2 + (dtheta_{k-1} x dv_k + dv_{k-1} x dtheta_k)/12`
//!   (rotation compensation plus two-sample sculling, Savage eq. 7.2.2.2.2-15 reduced);
//! - attitude: `c_lb(k) = exp(-[zeta x]) c_lb(k-1) exp([alpha x])`, `zeta = (omega_ie_l +
//!   omega_el_l) dt` at the interval's midpoint, both exponentials exact (Rodrigues);
//! - velocity: `v(k) = v(k-1) + (I - [zeta x]/2) c_lb(k-1) dv_b + (g_l - (2 omega_ie_l +
//!   omega_el_l) x v) dt`, gravity, Coriolis and transport terms evaluated at the midpoint;
//! - position: `c_el(k) = c_el(k-1) exp([xi x])`, `xi = omega_el_l dt` at the midpoint,
//!   `h(k) = h(k-1) - (v_z(k-1) + v_z(k)) dt / 2` (trapezoid).
//!
//! Midpoint quantities come from a predictor-corrector pass (the first pass predicts the state
//! at t_k with the rates at t_{k-1}, the second averages the rates at both ends), which makes the
//! velocity and position integration trapezoidal. `c_lb` and `c_el` are re-orthonormalised
//! every [`ORTHONORMALIZE_EVERY`] steps.
//!
//! The vertical channel is integrated free (no damping): it is unstable with a time constant of
//! about sqrt(R / 2g) ~ 570 s, as in every unaided INS; the aiding filter stabilises it.

use nalgebra::Matrix3;

use crate::earth::{MAX_HEIGHT, MIN_HEIGHT, earth_rate_l, gravity_l, sin_lat_of, transport_rate_l};
use crate::frames::{B, E, L, N, Rot, Vec3};
use crate::nvector::{Position, c_el_from_n_and_wander, c_nl_from_c_el, n_from_c_el};
use crate::rotation::{Euler, exp_so3, skew};

/// How often (in steps) `c_lb` and `c_el` are re-orthonormalised.
pub const ORTHONORMALIZE_EVERY: u64 = 16;

/// Largest accepted IMU interval [s].
pub const MAX_DT: f64 = 1.0;
/// Largest accepted specific force [m/s^2] (1000 g): anything larger is a data error.
pub const MAX_SPECIFIC_FORCE: f64 = 9806.65;

/// One IMU output: angle and velocity increments over an interval.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuIncrement {
    /// Integral of the angular rate of B relative to I over the interval, decomposed in B [rad].
    pub dtheta_ib_b: Vec3<B>,
    /// Integral of the specific force over the interval, decomposed in B [m/s].
    pub dv_ib_b: Vec3<B>,
    /// Length of the interval [s].
    pub dt: f64,
}

impl ImuIncrement {
    /// The part of the increment over a sub-interval of length `dt` that is the fraction
    /// `frac` of the whole, in proportion to time (constant rates over the interval).
    pub fn portion(&self, frac: f64, dt: f64) -> Self {
        Self {
            dtheta_ib_b: self.dtheta_ib_b * frac,
            dv_ib_b: self.dv_ib_b * frac,
            dt,
        }
    }
}

/// Why a strapdown step was refused. The state is unchanged when a step is refused.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum StrapdownError {
    /// An increment or the interval is NaN or infinite.
    #[error("IMU increment is not finite")]
    NotFinite,
    /// `dt <= 0`.
    #[error("IMU interval dt = {dt_s} s is not positive")]
    NonPositiveDt {
        /// The interval [s].
        dt_s: f64,
    },
    /// `dt > MAX_DT`.
    #[error("IMU interval dt = {dt_s} s exceeds {MAX_DT} s")]
    DtTooLarge {
        /// The interval [s].
        dt_s: f64,
    },
    /// `|dtheta| > pi` in one step.
    #[error("angle increment of {angle_rad} rad in one step exceeds pi")]
    RotationTooLarge {
        /// Norm of the angle increment [rad].
        angle_rad: f64,
    },
    /// Specific force above [`MAX_SPECIFIC_FORCE`].
    #[error("specific force of {f_mps2} m/s^2 exceeds 1000 g")]
    SpecificForceTooLarge {
        /// Norm of dv/dt [m/s^2].
        f_mps2: f64,
    },
    /// The integrated height left the supported range (diverged vertical channel).
    #[error("height {height_m} m left the supported range [{MIN_HEIGHT}, {MAX_HEIGHT}] m")]
    HeightOutOfRange {
        /// The height the step would have produced [m].
        height_m: f64,
    },
}

/// Navigation state: position, velocity and attitude at time `t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavState {
    /// Time [s].
    pub t: f64,
    /// Orientation of L relative to E (horizontal position and wander angle).
    pub c_el: Rot<E, L>,
    /// Height above the WGS-84 ellipsoid [m].
    pub h: f64,
    /// Velocity of B relative to E, decomposed in L [m/s].
    pub v_eb_l: Vec3<L>,
    /// Attitude: orientation of B relative to L.
    pub c_lb: Rot<L, B>,
}

impl NavState {
    /// State from a position, NED velocity, roll/pitch/heading (`c_nb`) and wander angle [rad].
    pub fn new(t: f64, pos: Position, v_eb_n: Vec3<N>, euler_nb: Euler, wander: f64) -> Self {
        let c_el = c_el_from_n_and_wander(&pos.n_eb_e, wander);
        let c_nl = c_nl_from_c_el(&c_el);
        let c_nb: Rot<N, B> = Rot::from_matrix_unchecked(euler_nb.to_dcm());
        Self {
            t,
            c_el,
            h: pos.h,
            v_eb_l: c_nl.transpose() * v_eb_n,
            c_lb: c_nl.transpose() * c_nb,
        }
    }
    /// Position (n-vector and height).
    pub fn position(&self) -> Position {
        Position {
            n_eb_e: n_from_c_el(&self.c_el),
            h: self.h,
        }
    }
    /// ECEF position `r_eb_e` [m].
    pub fn r_eb_e(&self) -> Vec3<E> {
        self.position().ecef()
    }
    /// `c_nl`: rotation by the wander angle.
    pub fn c_nl(&self) -> Rot<N, L> {
        c_nl_from_c_el(&self.c_el)
    }
    /// Velocity decomposed in NED [m/s].
    pub fn v_eb_n(&self) -> Vec3<N> {
        self.c_nl() * self.v_eb_l
    }
    /// Attitude relative to NED.
    pub fn c_nb(&self) -> Rot<N, B> {
        self.c_nl() * self.c_lb
    }
    /// Attitude relative to E (independent of the wander angle).
    pub fn c_eb(&self) -> Rot<E, B> {
        self.c_el * self.c_lb
    }
    /// Roll, pitch, heading relative to NED [rad] (output only).
    pub fn euler_nb(&self) -> Euler {
        Euler::from_dcm(self.c_nb().matrix())
    }
    /// Wander angle [rad] (output only).
    pub fn wander(&self) -> f64 {
        crate::nvector::wander_from_c_el(&self.c_el)
    }
}

/// The strapdown integrator: a [`NavState`] plus the previous increment for coning and sculling.
#[derive(Clone, Debug)]
pub struct Strapdown {
    state: NavState,
    prev: Option<(Vec3<B>, Vec3<B>)>,
    steps: u64,
}

impl Strapdown {
    /// Start integrating from `state`.
    pub fn new(state: NavState) -> Self {
        Self {
            state,
            prev: None,
            steps: 0,
        }
    }
    /// The current state.
    pub fn state(&self) -> &NavState {
        &self.state
    }
    /// Replace the state (e.g. after a filter correction). Keeps the coning/sculling history,
    /// which belongs to the IMU, not to the state.
    pub fn set_state(&mut self, state: NavState) {
        self.state = state;
    }
    /// Forget the previous increment (after a gap in the IMU stream).
    pub fn reset_history(&mut self) {
        self.prev = None;
    }
    /// Number of steps integrated.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Integrate one IMU increment whose interval ends at `t_end` (the sample's stamp): the
    /// state's time is set to `t_end` rather than accumulated, so that time always comes from
    /// the stamps. On error the state is left unchanged.
    pub fn step_to(&mut self, inc: &ImuIncrement, t_end: f64) -> Result<&NavState, StrapdownError> {
        if !t_end.is_finite() {
            return Err(StrapdownError::NotFinite);
        }
        let t0 = self.state.t;
        self.step(inc)?;
        debug_assert!(
            (t0 + inc.dt - t_end).abs() <= 1e-6 * inc.dt.max(1e-3),
            "interval {} s does not end at {t_end} s (starts {t0} s)",
            inc.dt
        );
        self.state.t = t_end;
        Ok(&self.state)
    }

    /// Integrate one IMU increment. On error the state is left unchanged.
    pub fn step(&mut self, inc: &ImuIncrement) -> Result<&NavState, StrapdownError> {
        validate(inc)?;
        let next = propagate(&self.state, self.prev.as_ref(), inc)?;
        self.state = next;
        self.prev = Some((inc.dtheta_ib_b, inc.dv_ib_b));
        self.steps += 1;
        if self.steps.is_multiple_of(ORTHONORMALIZE_EVERY) {
            self.state.c_lb = self.state.c_lb.orthonormalized();
            self.state.c_el = self.state.c_el.orthonormalized();
        }
        Ok(&self.state)
    }
}

/// Check an increment as [`Strapdown::step`] does: finite, 0 < dt <= [`MAX_DT`], rotation at
/// most pi, specific force at most [`MAX_SPECIFIC_FORCE`].
pub fn validate(inc: &ImuIncrement) -> Result<(), StrapdownError> {
    if !(inc.dtheta_ib_b.is_finite() && inc.dv_ib_b.is_finite() && inc.dt.is_finite()) {
        return Err(StrapdownError::NotFinite);
    }
    if inc.dt <= 0.0 {
        return Err(StrapdownError::NonPositiveDt { dt_s: inc.dt });
    }
    if inc.dt > MAX_DT {
        return Err(StrapdownError::DtTooLarge { dt_s: inc.dt });
    }
    let angle = inc.dtheta_ib_b.norm();
    if angle > core::f64::consts::PI {
        return Err(StrapdownError::RotationTooLarge { angle_rad: angle });
    }
    let f = inc.dv_ib_b.norm() / inc.dt;
    if f > MAX_SPECIFIC_FORCE {
        return Err(StrapdownError::SpecificForceTooLarge { f_mps2: f });
    }
    Ok(())
}

/// Rates that the velocity and attitude updates need at one end of the interval.
struct Rates {
    omega_ie_l: Vec3<L>,
    omega_el_l: Vec3<L>,
    g_l: Vec3<L>,
}

impl Rates {
    fn at(c_el: &Rot<E, L>, h: f64, v_eb_l: &Vec3<L>) -> Self {
        Self {
            omega_ie_l: earth_rate_l(c_el),
            omega_el_l: transport_rate_l(c_el, h, v_eb_l),
            g_l: gravity_l(c_el, h),
        }
    }
    fn mean(&self, other: &Self) -> Self {
        Self {
            omega_ie_l: (self.omega_ie_l + other.omega_ie_l) * 0.5,
            omega_el_l: (self.omega_el_l + other.omega_el_l) * 0.5,
            g_l: (self.g_l + other.g_l) * 0.5,
        }
    }
}

/// One step of the navigation equations (see the module documentation).
fn propagate(
    s0: &NavState,
    prev: Option<&(Vec3<B>, Vec3<B>)>,
    inc: &ImuIncrement,
) -> Result<NavState, StrapdownError> {
    let dt = inc.dt;
    let dth = inc.dtheta_ib_b;
    let dv = inc.dv_ib_b;
    // Coning and sculling (two-sample, previous-interval form) plus rotation compensation.
    let (alpha, dv_b) = match prev {
        Some((pth, pdv)) => (
            dth + pth.cross(&dth) * (1.0 / 12.0),
            dv + dth.cross(&dv) * 0.5 + (pth.cross(&dv) + pdv.cross(&dth)) * (1.0 / 12.0),
        ),
        None => (dth, dv + dth.cross(&dv) * 0.5),
    };
    let c_lb_dv = s0.c_lb * dv_b;

    let r0 = Rates::at(&s0.c_el, s0.h, &s0.v_eb_l);

    // Velocity update with the rates `r` and the mean velocity `v_mid` for the Coriolis term.
    let velocity = |r: &Rates, v_mid: &Vec3<L>| -> (Vec3<L>, Vec3<L>) {
        let zeta = (r.omega_ie_l + r.omega_el_l) * dt;
        let dv_sf = c_lb_dv - Vec3::from_vector(skew(zeta.vector()) * c_lb_dv.vector()) * 0.5;
        let coriolis = (r.omega_ie_l * 2.0 + r.omega_el_l).cross(v_mid);
        (s0.v_eb_l + dv_sf + (r.g_l - coriolis) * dt, zeta)
    };
    // Position update with the mean transport rate over the interval.
    let position = |omega_el_mid: &Vec3<L>, v1: &Vec3<L>| -> (Rot<E, L>, f64) {
        let xi = *omega_el_mid * dt;
        let c_el = Rot::from_matrix_unchecked(s0.c_el.matrix() * exp_so3(xi.vector()));
        let h = s0.h - 0.5 * (s0.v_eb_l.get(2) + v1.get(2)) * dt;
        (c_el, h)
    };

    // Pass 1: predict the end of the interval with the rates at its start.
    let (v1p, _) = velocity(&r0, &s0.v_eb_l);
    let omega_el_mid_p = (r0.omega_el_l + transport_rate_l(&s0.c_el, s0.h, &v1p)) * 0.5;
    let (c_el1p, h1p) = position(&omega_el_mid_p, &v1p);
    if !h1p.is_finite() || !(MIN_HEIGHT..=MAX_HEIGHT).contains(&h1p) {
        return Err(StrapdownError::HeightOutOfRange { height_m: h1p });
    }

    // Pass 2: trapezoid with the rates averaged over both ends.
    let r1 = Rates::at(&c_el1p, h1p, &v1p);
    let rm = r0.mean(&r1);
    let v_mid = (s0.v_eb_l + v1p) * 0.5;
    let (v1, zeta) = velocity(&rm, &v_mid);
    let omega_el_mid = (r0.omega_el_l + transport_rate_l(&c_el1p, h1p, &v1)) * 0.5;
    let (c_el1, h1) = position(&omega_el_mid, &v1);
    if !h1.is_finite() || !(MIN_HEIGHT..=MAX_HEIGHT).contains(&h1) {
        return Err(StrapdownError::HeightOutOfRange { height_m: h1 });
    }

    // Attitude: rotate the body by alpha relative to I, and L by zeta relative to I.
    let c_lb: Matrix3<f64> =
        exp_so3(&-zeta.into_vector()) * s0.c_lb.matrix() * exp_so3(alpha.vector());
    debug_assert!(sin_lat_of(&c_el1).abs() <= 1.0 + 1e-9);
    Ok(NavState {
        t: s0.t + dt,
        c_el: c_el1,
        h: h1,
        v_eb_l: v1,
        c_lb: Rot::from_matrix_unchecked(c_lb),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stationary_state() -> NavState {
        NavState::new(
            0.0,
            Position::from_lat_lon(0.5, 0.1, 10.0).unwrap(),
            Vec3::zeros(),
            Euler::from_deg(1.0, 2.0, 3.0),
            0.3,
        )
    }

    #[test]
    fn bad_increments_are_refused_and_leave_the_state_alone() {
        let mut sd = Strapdown::new(stationary_state());
        let before = *sd.state();
        let ok = ImuIncrement {
            dtheta_ib_b: Vec3::zeros(),
            dv_ib_b: Vec3::new(0.0, 0.0, -0.098),
            dt: 0.01,
        };
        let cases = [
            (
                ImuIncrement { dt: 0.0, ..ok },
                StrapdownError::NonPositiveDt { dt_s: 0.0 },
            ),
            (
                ImuIncrement { dt: -0.01, ..ok },
                StrapdownError::NonPositiveDt { dt_s: -0.01 },
            ),
            (
                ImuIncrement { dt: 1.5, ..ok },
                StrapdownError::DtTooLarge { dt_s: 1.5 },
            ),
            (
                ImuIncrement { dt: f64::NAN, ..ok },
                StrapdownError::NotFinite,
            ),
            (
                ImuIncrement {
                    dtheta_ib_b: Vec3::new(f64::INFINITY, 0.0, 0.0),
                    ..ok
                },
                StrapdownError::NotFinite,
            ),
            (
                ImuIncrement {
                    dtheta_ib_b: Vec3::new(3.2, 0.0, 0.0),
                    ..ok
                },
                StrapdownError::RotationTooLarge { angle_rad: 3.2 },
            ),
            (
                ImuIncrement {
                    dv_ib_b: Vec3::new(0.0, 0.0, 200.0),
                    ..ok
                },
                StrapdownError::SpecificForceTooLarge { f_mps2: 20000.0 },
            ),
        ];
        for (inc, want) in cases {
            assert_eq!(sd.step(&inc).unwrap_err(), want);
            assert_eq!(*sd.state(), before);
            assert_eq!(sd.steps(), 0);
        }
        sd.step(&ok).unwrap();
        assert_eq!(sd.steps(), 1);
    }

    #[test]
    fn diverging_height_is_an_error_not_a_nan() {
        let mut state = stationary_state();
        state.h = MAX_HEIGHT - 1.0;
        state.v_eb_l = Vec3::new(0.0, 0.0, -1000.0);
        let mut sd = Strapdown::new(state);
        let inc = ImuIncrement {
            dtheta_ib_b: Vec3::zeros(),
            dv_ib_b: Vec3::zeros(),
            dt: 0.01,
        };
        assert!(matches!(
            sd.step(&inc),
            Err(StrapdownError::HeightOutOfRange { .. })
        ));
        assert_eq!(*sd.state(), state);
    }

    #[test]
    fn state_accessors_round_trip_ned() {
        let s = stationary_state();
        let e = s.euler_nb();
        assert!((e.roll - 1f64.to_radians()).abs() < 1e-12);
        assert!((e.pitch - 2f64.to_radians()).abs() < 1e-12);
        assert!((e.yaw - 3f64.to_radians()).abs() < 1e-12);
        assert!((s.wander() - 0.3).abs() < 1e-12);
        let (lat, lon) = s.position().lat_lon();
        assert!((lat - 0.5).abs() < 1e-14 && (lon - 0.1).abs() < 1e-14);
    }
}
