//! Trajectory simulator (NavLab paper section 2.1): the vehicle's motion is given as the body's
//! angular rate relative to L, `omega_lb_b(t)`, and the derivative of its velocity relative to
//! E decomposed in B, `vdot_eb_b(t)`, per segment. The truth is integrated with classical
//! Runge-Kutta (4th order) over sub-steps that end exactly at every segment boundary, profile
//! knot, IMU time and measurement time, so no integrand kink falls inside a step.
//!
//! State: `c_el`, `h`, `c_lb`, `v_eb_b`, plus the running integrals of `omega_ib_b` and
//! `f_ib_b` over the current IMU interval (the IMU's increments). Equations
//! (Groves (2013) eqs. 5.xx rewritten for L and B):
//! - `v_eb_l = c_lb v_eb_b`, `omega_el_l` from the curvature of the ellipsoid (transport rate),
//! - `d c_el / dt = c_el [omega_el_l x]`, `dh/dt = -v_eb_l,z`,
//! - `d c_lb / dt = c_lb [omega_lb_b x]`, `d v_eb_b / dt = vdot_eb_b`,
//! - `omega_ib_b = omega_lb_b + c_bl (omega_ie_l + omega_el_l)`,
//! - `f_ib_b = c_bl (vdot_eb_l + (2 omega_ie_l + omega_el_l) x v_eb_l - g_l)` with
//!   `vdot_eb_l = c_lb (omega_lb_b x v_eb_b + vdot_eb_b)`.
//!
//! With no segments and a horizontal initial velocity the body is fixed in L and the vehicle
//! goes around the Earth at constant height.

use nalgebra::{Matrix3, SVector, Vector3};

use crate::dataset::records::TruthRecord;
use crate::earth::{OMEGA_IE, earth_rate_l, gravity_l, transport_rate_l};
use crate::frames::{B, E, I, L, Rot, Vec3};
use crate::nvector::{Position, c_el_from_n_and_wander, c_nl_from_c_el};
use crate::rotation::{Euler, orthonormalize, rot_z, skew};
use crate::strapdown::{ImuIncrement, NavState};

/// A vector-valued function of time within a segment: constant, or piecewise linear through
/// knots (times relative to the segment start; constant before the first and after the last).
#[derive(Clone, Debug, PartialEq)]
pub enum Profile {
    /// The same value throughout the segment.
    Constant(Vector3<f64>),
    /// Linear interpolation between `(t_s[i], value[i])`; `t_s` strictly increasing.
    PiecewiseLinear {
        /// Knot times relative to the segment start [s].
        t_s: Vec<f64>,
        /// Values at the knots.
        value: Vec<Vector3<f64>>,
    },
}

impl Profile {
    /// The zero function.
    pub fn zero() -> Self {
        Profile::Constant(Vector3::zeros())
    }
    /// Value at `tau` seconds into the segment.
    pub fn at(&self, tau: f64) -> Vector3<f64> {
        match self {
            Profile::Constant(v) => *v,
            Profile::PiecewiseLinear { t_s, value } => {
                if tau <= t_s[0] {
                    return value[0];
                }
                for i in 1..t_s.len() {
                    if tau <= t_s[i] {
                        let w = (tau - t_s[i - 1]) / (t_s[i] - t_s[i - 1]);
                        return value[i - 1] * (1.0 - w) + value[i] * w;
                    }
                }
                value[value.len() - 1]
            }
        }
    }
    fn knots(&self) -> &[f64] {
        match self {
            Profile::Constant(_) => &[],
            Profile::PiecewiseLinear { t_s, .. } => t_s,
        }
    }
}

/// One segment of the motion.
#[derive(Clone, Debug, PartialEq)]
pub struct Segment {
    /// Length [s], > 0.
    pub duration: f64,
    /// Angular rate of B relative to L, decomposed in B [rad/s].
    pub omega_lb_b: Profile,
    /// Time derivative of the velocity of B relative to E decomposed in B [m/s^2].
    pub vdot_eb_b: Profile,
}

/// Initial condition and motion of a trajectory.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectorySpec {
    /// Initial position.
    pub position: Position,
    /// Initial roll, pitch, heading relative to NED.
    pub euler_nb: Euler,
    /// Initial velocity relative to E, decomposed in NED [m/s].
    pub v_eb_n: Vector3<f64>,
    /// Initial wander angle [rad].
    pub wander: f64,
    /// The segments, in order. After the last one the inputs are zero.
    pub segments: Vec<Segment>,
    /// Mission length [s] (at least the sum of the segment durations).
    pub duration: f64,
}

impl TrajectorySpec {
    /// Motion inputs `(omega_lb_b, vdot_eb_b)` at mission time `t`. At a boundary the later
    /// segment applies. (The integrator does not use this: its sub-steps end at boundaries
    /// and each RK4 step evaluates its own segment's profile, also at the step's end.)
    pub fn inputs(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let mut start = 0.0;
        for seg in &self.segments {
            if t < start + seg.duration {
                return (seg.omega_lb_b.at(t - start), seg.vdot_eb_b.at(t - start));
            }
            start += seg.duration;
        }
        (Vector3::zeros(), Vector3::zeros())
    }

    /// Inputs at `t` evaluated on the segment that contains the open interval starting at
    /// `step_start` (so that the end point of a step uses its own segment's profile).
    fn inputs_in(&self, seg: Option<(usize, f64)>, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        match seg {
            Some((i, start)) => {
                let s = &self.segments[i];
                (s.omega_lb_b.at(t - start), s.vdot_eb_b.at(t - start))
            }
            None => (Vector3::zeros(), Vector3::zeros()),
        }
    }

    /// The segment (index, start time) that contains `t`. A boundary belongs to the later
    /// segment, or with `left_limit` to the earlier one (the inputs' left limit; at 0 the first
    /// segment either way, after the end none).
    fn segment_at(&self, t: f64, left_limit: bool) -> Option<(usize, f64)> {
        let mut start = 0.0;
        for (i, seg) in self.segments.iter().enumerate() {
            let end = start + seg.duration;
            if t < end || (left_limit && t == end) {
                return Some((i, start));
            }
            start = end;
        }
        None
    }

    /// All times where an input has a kink or a jump (segment boundaries and profile knots),
    /// sorted.
    pub fn breakpoints(&self) -> Vec<f64> {
        let mut out = Vec::new();
        let mut start = 0.0;
        for seg in &self.segments {
            out.push(start);
            for k in seg.omega_lb_b.knots().iter().chain(seg.vdot_eb_b.knots()) {
                out.push(start + k);
            }
            start += seg.duration;
        }
        out.push(start);
        out.sort_by(f64::total_cmp);
        out.dedup();
        out
    }
}

/// The true state at one time, with everything the sensor simulators need.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Truth {
    /// Mission time [s].
    pub t: f64,
    /// Orientation of L relative to E.
    pub c_el: Rot<E, L>,
    /// Height above the ellipsoid [m].
    pub h: f64,
    /// Attitude of B relative to L.
    pub c_lb: Rot<L, B>,
    /// Velocity of B relative to E, decomposed in B [m/s].
    pub v_eb_b: Vec3<B>,
    /// Velocity of B relative to E, decomposed in L [m/s].
    pub v_eb_l: Vec3<L>,
    /// Angular rate of B relative to I, decomposed in B [rad/s].
    pub omega_ib_b: Vec3<B>,
    /// Angular rate of B relative to L, decomposed in B [rad/s] (the commanded input).
    pub omega_lb_b: Vec3<B>,
    /// Specific force, decomposed in B [m/s^2].
    pub f_ib_b: Vec3<B>,
    /// Acceleration of B relative to E as seen in L, `d v_eb_l / dt` [m/s^2].
    pub vdot_eb_l: Vec3<L>,
}

/// What a dataset keeps of the truth (the simulator adds the bias truths it knows).
impl From<&Truth> for TruthRecord {
    fn from(t: &Truth) -> Self {
        Self {
            t: t.t,
            c_el: t.c_el,
            h: t.h,
            c_lb: t.c_lb,
            v_eb_l: t.v_eb_l,
            omega_ib_b: t.omega_ib_b,
            f_ib_b: t.f_ib_b,
            gyro_bias_b: Vector3::zeros(),
            accel_bias_b: Vector3::zeros(),
        }
    }
}

impl Truth {
    /// The navigation state this truth corresponds to.
    pub fn nav_state(&self) -> NavState {
        NavState {
            t: self.t,
            c_el: self.c_el,
            h: self.h,
            v_eb_l: self.v_eb_l,
            c_lb: self.c_lb,
        }
    }
    /// Position.
    pub fn position(&self) -> Position {
        self.nav_state().position()
    }
    /// Angular rate of B relative to E, decomposed in B [rad/s].
    pub fn omega_eb_b(&self) -> Vec3<B> {
        self.omega_ib_b - (self.c_el * self.c_lb).transpose() * Vec3::<E>::new(0.0, 0.0, OMEGA_IE)
    }
    /// `c_ie` at this time: E turned by `omega_ie t` about z relative to I (E and I coincide at
    /// t = 0).
    pub fn c_ie(&self) -> Rot<I, E> {
        Rot::from_matrix_unchecked(rot_z(OMEGA_IE * self.t))
    }
    /// Position relative to the Earth's centre decomposed in I [m].
    pub fn r_ib_i(&self) -> Vec3<I> {
        self.c_ie() * self.position().ecef()
    }
    /// Velocity relative to I decomposed in I: `c_ie (v_eb_e + omega_ie x r_eb_e)` [m/s].
    pub fn v_ib_i(&self) -> Vec3<I> {
        let r = self.position().ecef();
        let v_e = self.c_el * self.v_eb_l;
        self.c_ie() * (v_e + Vec3::<E>::new(0.0, 0.0, OMEGA_IE).cross(&r))
    }
}

const N: usize = 28;
type State = SVector<f64, N>;

fn pack(c_el: &Matrix3<f64>, h: f64, c_lb: &Matrix3<f64>, v_b: &Vector3<f64>) -> State {
    let mut s = State::zeros();
    s.fixed_rows_mut::<9>(0).copy_from_slice(c_el.as_slice());
    s[9] = h;
    s.fixed_rows_mut::<9>(10).copy_from_slice(c_lb.as_slice());
    s.fixed_rows_mut::<3>(19).copy_from(v_b);
    s
}

fn mat(s: &State, at: usize) -> Matrix3<f64> {
    Matrix3::from_column_slice(&s.as_slice()[at..at + 9])
}

/// Derivative of the state and the instantaneous `(omega_ib_b, f_ib_b, vdot_eb_l, v_eb_l)`.
fn derivative(
    s: &State,
    omega_lb_b: &Vector3<f64>,
    vdot_eb_b: &Vector3<f64>,
) -> (State, [Vector3<f64>; 4]) {
    let c_el = Rot::<E, L>::from_matrix_unchecked(mat(s, 0));
    let h = s[9];
    let c_lb = mat(s, 10);
    let v_b: Vector3<f64> = s.fixed_rows::<3>(19).into_owned();
    let v_l = Vec3::<L>::from_vector(c_lb * v_b);
    let omega_el_l = transport_rate_l(&c_el, h, &v_l);
    let omega_ie_l = earth_rate_l(&c_el);
    let g_l = gravity_l(&c_el, h);
    let vdot_l = Vec3::<L>::from_vector(c_lb * (omega_lb_b.cross(&v_b) + vdot_eb_b));
    let f_l = vdot_l + (omega_ie_l * 2.0 + omega_el_l).cross(&v_l) - g_l;
    let c_bl = c_lb.transpose();
    let f_b = c_bl * f_l.vector();
    let omega_ib_b = omega_lb_b + c_bl * (omega_ie_l + omega_el_l).vector();

    let mut d = State::zeros();
    let dc_el = c_el.matrix() * skew(omega_el_l.vector());
    d.fixed_rows_mut::<9>(0).copy_from_slice(dc_el.as_slice());
    d[9] = -v_l.get(2);
    let dc_lb = c_lb * skew(omega_lb_b);
    d.fixed_rows_mut::<9>(10).copy_from_slice(dc_lb.as_slice());
    d.fixed_rows_mut::<3>(19).copy_from(vdot_eb_b);
    d.fixed_rows_mut::<3>(22).copy_from(&omega_ib_b);
    d.fixed_rows_mut::<3>(25).copy_from(&f_b);
    (
        d,
        [omega_ib_b, f_b, vdot_l.into_vector(), v_l.into_vector()],
    )
}

/// Integrates a [`TrajectorySpec`] and yields the truth and the exact IMU increments.
#[derive(Clone, Debug)]
pub struct TrajectorySimulator {
    spec: TrajectorySpec,
    breakpoints: Vec<f64>,
    next_break: usize,
    state: State,
    t: f64,
    t_imu_start: f64,
    max_substep: f64,
}

impl TrajectorySimulator {
    /// Start at t = 0. `max_substep` [s] bounds the RK4 step (e.g. 1 ms).
    pub fn new(spec: TrajectorySpec, max_substep: f64) -> Self {
        let c_el = c_el_from_n_and_wander(&spec.position.n_eb_e, spec.wander);
        let c_nl = c_nl_from_c_el(&c_el);
        let c_nb = spec.euler_nb.to_dcm();
        let c_lb = c_nl.matrix().transpose() * c_nb;
        let v_b = c_nb.transpose() * spec.v_eb_n;
        let state = pack(c_el.matrix(), spec.position.h, &c_lb, &v_b);
        let breakpoints = spec.breakpoints();
        Self {
            spec,
            breakpoints,
            next_break: 0,
            state,
            t: 0.0,
            t_imu_start: 0.0,
            max_substep,
        }
    }

    /// The trajectory being simulated.
    pub fn spec(&self) -> &TrajectorySpec {
        &self.spec
    }

    /// Current time [s].
    pub fn t(&self) -> f64 {
        self.t
    }

    /// The truth at the current time. Where an input jumps (a segment boundary), the rates
    /// and the specific force are its left limit: what the IMU increment ending here measured,
    /// so that a sensor sampled at the boundary (a lever arm's `omega x l`, a zero-rate update)
    /// agrees with the IMU up to it instead of with the interval after it.
    pub fn truth(&self) -> Truth {
        let seg = self.spec.segment_at(self.t, true);
        let (omega_lb_b, vdot_eb_b) = self.spec.inputs_in(seg, self.t);
        let (_, [omega_ib_b, f_b, vdot_l, v_l]) = derivative(&self.state, &omega_lb_b, &vdot_eb_b);
        Truth {
            t: self.t,
            c_el: Rot::from_matrix_unchecked(mat(&self.state, 0)),
            h: self.state[9],
            c_lb: Rot::from_matrix_unchecked(mat(&self.state, 10)),
            v_eb_b: Vec3::from_vector(self.state.fixed_rows::<3>(19).into_owned()),
            v_eb_l: Vec3::from_vector(v_l),
            omega_ib_b: Vec3::from_vector(omega_ib_b),
            omega_lb_b: Vec3::from_vector(omega_lb_b),
            f_ib_b: Vec3::from_vector(f_b),
            vdot_eb_l: Vec3::from_vector(vdot_l),
        }
    }

    /// Integrate forward to `t_end` (>= current time), splitting at breakpoints.
    pub fn advance_to(&mut self, t_end: f64) {
        while self.t < t_end {
            while self.next_break < self.breakpoints.len()
                && self.breakpoints[self.next_break] <= self.t
            {
                self.next_break += 1;
            }
            let stop = match self.breakpoints.get(self.next_break) {
                Some(&b) if b < t_end => b,
                _ => t_end,
            };
            let span = stop - self.t;
            let n = (span / self.max_substep).ceil().max(1.0) as usize;
            let seg = self.spec.segment_at(self.t, false);
            let t0 = self.t;
            for i in 0..n {
                let ta = t0 + span * (i as f64 / n as f64);
                let tb = if i + 1 == n {
                    stop
                } else {
                    t0 + span * ((i + 1) as f64 / n as f64)
                };
                self.rk4(seg, ta, tb);
            }
            self.t = stop;
        }
    }

    fn rk4(&mut self, seg: Option<(usize, f64)>, ta: f64, tb: f64) {
        let h = tb - ta;
        let tm = ta + 0.5 * h;
        let (wa, aa) = self.spec.inputs_in(seg, ta);
        let (wm, am) = self.spec.inputs_in(seg, tm);
        let (wb, ab) = self.spec.inputs_in(seg, tb);
        let y = self.state;
        let (k1, _) = derivative(&y, &wa, &aa);
        let (k2, _) = derivative(&(y + k1 * (0.5 * h)), &wm, &am);
        let (k3, _) = derivative(&(y + k2 * (0.5 * h)), &wm, &am);
        let (k4, _) = derivative(&(y + k3 * h), &wb, &ab);
        self.state = y + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
    }

    /// Integrate to `t_end` and return the exact (error-free) IMU increment accumulated since
    /// the previous call, then start a new interval. Re-orthonormalises the DCMs.
    pub fn imu_interval(&mut self, t_end: f64) -> ImuIncrement {
        self.advance_to(t_end);
        let dtheta: Vector3<f64> = self.state.fixed_rows::<3>(22).into_owned();
        let dv: Vector3<f64> = self.state.fixed_rows::<3>(25).into_owned();
        self.state.fixed_rows_mut::<6>(22).fill(0.0);
        let c_el = orthonormalize(&mat(&self.state, 0));
        let c_lb = orthonormalize(&mat(&self.state, 10));
        self.state
            .fixed_rows_mut::<9>(0)
            .copy_from_slice(c_el.as_slice());
        self.state
            .fixed_rows_mut::<9>(10)
            .copy_from_slice(c_lb.as_slice());
        let dt = t_end - self.t_imu_start;
        self.t_imu_start = t_end;
        ImuIncrement {
            dtheta_ib_b: Vec3::from_vector(dtheta),
            dv_ib_b: Vec3::from_vector(dv),
            dt,
        }
    }
}
