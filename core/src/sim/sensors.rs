//! Sensor simulators (NavLab paper section 2.2). Every model is seeded with its own random
//! stream, so adding a sensor to a scenario does not change the others' errors.
//!
//! IMU, per axis of each triad (gyro: angle increments, accelerometer: velocity increments):
//! `y = (I + diag(scale)) (I + [misalignment x]) x_true + (b_const + b_gm) dt + w`,
//! with `w ~ N(0, density^2 dt)` (ARW / VRW) and the first-order Gauss-Markov bias
//! `b_gm(k+1) = phi b_gm(k) + sigma sqrt(1 - phi^2) n`, `phi = exp(-dt / tau)`, started in its
//! stationary distribution.

use nalgebra::{Matrix3, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::dataset::records::{MeasValue, SensorInfo, SensorKind};
use crate::earth::Ellipsoid;
use crate::frames::{B, E, N, Vec3};
use crate::nvector::{Position, c_en_from_n, ecef_to_n_and_h};
use crate::rotation::{Euler, exp_so3, wrap_pi};
use crate::sim::timing::Timing;
use crate::sim::trajectory::Truth;
use crate::strapdown::ImuIncrement;

/// A scalar error parameter that is constant or changes at given times (piecewise constant:
/// `value[i]` holds from `t_s[i]` until `t_s[i + 1]`; before `t_s[0]` the first value holds).
#[derive(Clone, Debug, PartialEq)]
pub enum Param {
    /// The same value for the whole mission.
    Constant(f64),
    /// Piecewise constant in time.
    Steps {
        /// Change times [s], increasing.
        t_s: Vec<f64>,
        /// Values from each change time on.
        value: Vec<f64>,
    },
}

impl Param {
    /// The value at time `t` [s].
    pub fn at(&self, t: f64) -> f64 {
        match self {
            Param::Constant(v) => *v,
            Param::Steps { t_s, value } => {
                let i = t_s.partition_point(|&ti| ti <= t);
                value[i.saturating_sub(1)]
            }
        }
    }
    /// Every value it takes.
    pub fn values(&self) -> Vec<f64> {
        match self {
            Param::Constant(v) => vec![*v],
            Param::Steps { value, .. } => value.clone(),
        }
    }
}

/// A seeded random stream: `stream` selects an independent sequence for each sensor.
pub fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    rng.sample(StandardNormal)
}

fn normal3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::new(normal(rng), normal(rng), normal(rng))
}

/// Error model of one sensor triad, in SI units (rad or m/s based).
#[derive(Clone, Debug, PartialEq)]
pub struct TriadErrors {
    /// Constant bias [rad/s or m/s^2] (fixed part).
    pub bias: Vector3<f64>,
    /// Sigma of a random constant bias drawn once per run [rad/s or m/s^2].
    pub bias_sigma: f64,
    /// Sigma of the first-order Gauss-Markov bias [rad/s or m/s^2].
    pub gm_sigma: f64,
    /// Correlation time of the Gauss-Markov bias [s].
    pub gm_tau: f64,
    /// White noise density [rad/s/sqrt(Hz) = rad/sqrt(s), or m/s/sqrt(s)].
    pub white: f64,
    /// Scale factor errors [-] (fractions, not ppm): fixed part.
    pub scale: Vector3<f64>,
    /// Sigma of a random constant scale factor error drawn once per run [-].
    pub scale_sigma: f64,
    /// Misalignment: small rotation of the triad relative to B [rad].
    pub misalignment: Vector3<f64>,
}

impl TriadErrors {
    /// A perfect triad.
    pub fn none() -> Self {
        Self {
            bias: Vector3::zeros(),
            bias_sigma: 0.0,
            gm_sigma: 0.0,
            gm_tau: 1.0,
            white: 0.0,
            scale: Vector3::zeros(),
            scale_sigma: 0.0,
            misalignment: Vector3::zeros(),
        }
    }
}

/// IMU error model.
#[derive(Clone, Debug, PartialEq)]
pub struct ImuModel {
    /// Gyro triad errors.
    pub gyro: TriadErrors,
    /// Accelerometer triad errors.
    pub accel: TriadErrors,
}

/// Running state of one simulated triad.
#[derive(Clone, Debug)]
struct TriadState {
    bias_const: Vector3<f64>,
    gm: Vector3<f64>,
    gain: Matrix3<f64>,
}

/// The IMU simulator: corrupts exact increments with its error model.
#[derive(Clone, Debug)]
pub struct ImuSimulator {
    model: ImuModel,
    gyro: TriadState,
    accel: TriadState,
    rng: ChaCha8Rng,
}

impl ImuSimulator {
    /// A simulator with its own random stream.
    pub fn new(model: ImuModel, mut rng: ChaCha8Rng) -> Self {
        let init = |e: &TriadErrors, rng: &mut ChaCha8Rng| TriadState {
            bias_const: e.bias + normal3(rng) * e.bias_sigma,
            gm: normal3(rng) * e.gm_sigma,
            gain: Matrix3::from_diagonal(
                &(Vector3::repeat(1.0) + e.scale + normal3(rng) * e.scale_sigma),
            ) * exp_so3(&e.misalignment),
        };
        let gyro = init(&model.gyro, &mut rng);
        let accel = init(&model.accel, &mut rng);
        Self {
            model,
            gyro,
            accel,
            rng,
        }
    }

    /// The constant biases this run drew [rad/s], [m/s^2] (gyro, accelerometer).
    pub fn constant_biases(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.gyro.bias_const, self.accel.bias_const)
    }

    /// The current Gauss-Markov biases (gyro, accelerometer).
    pub fn gm_biases(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.gyro.gm, self.accel.gm)
    }

    /// The total current biases, constant plus Gauss-Markov (gyro [rad/s], accel [m/s^2]).
    pub fn total_biases(&self) -> (Vector3<f64>, Vector3<f64>) {
        (
            self.gyro.bias_const + self.gyro.gm,
            self.accel.bias_const + self.accel.gm,
        )
    }

    /// The scale factor errors this run drew (gyro, accel) [-].
    pub fn scale_factors(&self) -> (Vector3<f64>, Vector3<f64>) {
        let d = |g: &Matrix3<f64>| Vector3::new(g[(0, 0)], g[(1, 1)], g[(2, 2)]).add_scalar(-1.0);
        (d(&self.gyro.gain), d(&self.accel.gain))
    }

    /// Measured increments from exact ones.
    pub fn corrupt(&mut self, exact: &ImuIncrement) -> ImuIncrement {
        let dt = exact.dt;
        let dtheta = step(
            &self.model.gyro,
            &mut self.gyro,
            exact.dtheta_ib_b.vector(),
            dt,
            &mut self.rng,
        );
        let dv = step(
            &self.model.accel,
            &mut self.accel,
            exact.dv_ib_b.vector(),
            dt,
            &mut self.rng,
        );
        ImuIncrement {
            dtheta_ib_b: Vec3::from_vector(dtheta),
            dv_ib_b: Vec3::from_vector(dv),
            dt,
        }
    }
}

fn step(
    e: &TriadErrors,
    s: &mut TriadState,
    x: &Vector3<f64>,
    dt: f64,
    rng: &mut ChaCha8Rng,
) -> Vector3<f64> {
    // The Gauss-Markov bias is taken as constant over the interval, then stepped exactly.
    let y = s.gain * x + (s.bias_const + s.gm) * dt + normal3(rng) * (e.white * dt.sqrt());
    if e.gm_sigma > 0.0 {
        let phi = (-dt / e.gm_tau).exp();
        s.gm = s.gm * phi + normal3(rng) * (e.gm_sigma * (1.0 - phi * phi).sqrt());
    }
    y
}

/// A first-order Gauss-Markov process sampled at irregular times (exact discretisation).
#[derive(Clone, Debug)]
struct GaussMarkov2 {
    sigma: f64,
    tau: f64,
    value: Vector2<f64>,
    t: Option<f64>,
}

impl GaussMarkov2 {
    fn sample(&mut self, t: f64, rng: &mut ChaCha8Rng) -> Vector2<f64> {
        if self.sigma == 0.0 {
            return Vector2::zeros();
        }
        let n = Vector2::new(normal(rng), normal(rng));
        self.value = match self.t {
            None => n * self.sigma,
            Some(t0) => {
                let phi = (-(t - t0) / self.tau).exp();
                self.value * phi + n * (self.sigma * (1.0 - phi * phi).sqrt())
            }
        };
        self.t = Some(t);
        self.value
    }
}

/// A wild point injected into a position sensor: the first fix at or after `t_s` is displaced
/// by `north_m`, `east_m`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WildPoint {
    /// Time [s].
    pub t_s: f64,
    /// North displacement [m].
    pub north_m: f64,
    /// East displacement [m].
    pub east_m: f64,
}

/// Error model of an aiding sensor, by kind. Sigmas and biases may change in time.
#[derive(Clone, Debug, PartialEq)]
pub enum AidingModel {
    /// Horizontal (and optionally vertical) position.
    Position {
        /// White noise per horizontal axis [m].
        sigma_m: Param,
        /// Gauss-Markov noise per horizontal axis [m] and its correlation time [s].
        gm_sigma_m: f64,
        /// Correlation time [s].
        gm_tau_s: f64,
        /// Sigma of the height, if the height is measured [m].
        height_sigma_m: Option<Param>,
        /// Wild points.
        wild_points: Vec<WildPoint>,
    },
    /// Depth: bias [m] and white noise [m].
    Depth {
        /// White noise [m].
        sigma_m: Param,
        /// Bias [m].
        bias_m: Param,
    },
    /// Height: bias [m] and white noise [m].
    Height {
        /// White noise [m].
        sigma_m: Param,
        /// Bias [m].
        bias_m: Param,
    },
    /// DVL: `v = (1 + scale) c_misalignment v_true + bias + noise`, no output while
    /// bottom lock is lost.
    Dvl {
        /// White noise per axis [m/s].
        sigma_mps: Param,
        /// Scale factor error [-].
        scale: f64,
        /// Bias per axis [m/s].
        bias_mps: Vector3<f64>,
        /// Misalignment of the DVL axes relative to B [rad] (roll, pitch, yaw).
        misalignment: Vector3<f64>,
        /// Intervals `[start, end)` without bottom lock [s].
        lock_loss: Vec<(f64, f64)>,
    },
    /// Heading: bias [rad] and white noise [rad].
    Heading {
        /// White noise [rad].
        sigma_rad: Param,
        /// Bias [rad].
        bias_rad: Param,
    },
    /// ZUPT: emitted only while the truth is at rest.
    Zupt {
        /// Sigma of the zero velocity per axis [m/s].
        sigma_mps: Param,
    },
    /// Range to the transponder: bias [m] and white noise [m].
    Range {
        /// White noise [m].
        sigma_m: Param,
        /// Bias [m].
        bias_m: Param,
    },
    /// GNSS velocity of the antenna (at the lever arm) in north, east, down: white noise.
    Velocity {
        /// White noise of north and of east [m/s].
        sigma_mps: Param,
        /// White noise of down [m/s].
        vertical_sigma_mps: Param,
    },
    /// Non-holonomic constraint: emits the constraint (zero sideways and vertical velocity)
    /// plus white noise of `sigma_mps`, whatever the truth does. The simulated vehicle obeys it
    /// at the IMU's point while `vdot_eb_b` has no sideways or vertical part; a sideways
    /// `vdot_eb_b` makes a skid that the constraint does not know about, as on a real car.
    Nhc {
        /// White noise [m/s].
        sigma_mps: Param,
    },
    /// Odometer: `(1 + scale)` times the forward velocity of the wheel's point, plus white
    /// noise.
    Odometer {
        /// White noise [m/s].
        sigma_mps: Param,
        /// Scale factor error [-].
        scale: f64,
    },
    /// Zero angular rate: emitted only while the truth is at rest, white noise per axis.
    Zaru {
        /// White noise per axis [rad/s].
        sigma_rad_s: Param,
    },
}

impl AidingModel {
    /// The sensor kind of this model.
    pub fn kind(&self) -> SensorKind {
        match self {
            AidingModel::Position { .. } => SensorKind::Position,
            AidingModel::Depth { .. } => SensorKind::Depth,
            AidingModel::Height { .. } => SensorKind::Height,
            AidingModel::Dvl { .. } => SensorKind::Dvl,
            AidingModel::Heading { .. } => SensorKind::Heading,
            AidingModel::Zupt { .. } => SensorKind::Zupt,
            AidingModel::Range { .. } => SensorKind::Range,
            AidingModel::Velocity { .. } => SensorKind::Velocity,
            AidingModel::Nhc { .. } => SensorKind::Nhc,
            AidingModel::Odometer { .. } => SensorKind::Odometer,
            AidingModel::Zaru { .. } => SensorKind::Zaru,
        }
    }
}

/// A configured aiding sensor: what it is, when it measures, how it errs.
#[derive(Clone, Debug, PartialEq)]
pub struct AidingSpec {
    /// Fixed properties (name, lever arm, transponder).
    pub info: SensorInfo,
    /// Measurement times.
    pub timing: Timing,
    /// Error model.
    pub model: AidingModel,
    /// How long after its time of validity each measurement is delivered (a USBL fix relayed
    /// from a surface vessel): the records come out in arrival order [s].
    pub delivery_delay_s: f64,
}

/// The simulator of one aiding sensor.
#[derive(Clone, Debug)]
pub struct AidingSimulator {
    spec: AidingSpec,
    rng: ChaCha8Rng,
    gm: GaussMarkov2,
    next_wild: usize,
}

/// Speed and angular rate below which the truth counts as stationary for ZUPTs.
const REST_SPEED_MPS: f64 = 1e-9;
const REST_RATE_RAD_S: f64 = 1e-9;

impl AidingSimulator {
    /// A simulator with its own random stream.
    pub fn new(spec: AidingSpec, rng: ChaCha8Rng) -> Self {
        let (sigma, tau) = match &spec.model {
            AidingModel::Position {
                gm_sigma_m,
                gm_tau_s,
                ..
            } => (*gm_sigma_m, *gm_tau_s),
            _ => (0.0, 1.0),
        };
        Self {
            spec,
            rng,
            gm: GaussMarkov2 {
                sigma,
                tau,
                value: Vector2::zeros(),
                t: None,
            },
            next_wild: 0,
        }
    }

    /// The sensor's specification.
    pub fn spec(&self) -> &AidingSpec {
        &self.spec
    }

    /// The measurement at `truth.t`, or `None` where the sensor gives none (DVL without bottom
    /// lock, ZUPT while moving).
    pub fn measure(&mut self, truth: &Truth) -> Option<MeasValue> {
        let t = truth.t;
        let c_eb = truth.c_el * truth.c_lb;
        let lever = Vec3::<B>::from_vector(self.spec.info.lever_arm_b);
        let r_sensor: Vec3<E> = truth.position().ecef() + c_eb * lever;
        let rng = &mut self.rng;
        Some(match &self.spec.model {
            AidingModel::Position {
                sigma_m,
                height_sigma_m,
                wild_points,
                ..
            } => {
                let sigma = sigma_m.at(t);
                let gm = self.gm.sample(t, rng);
                let mut north = sigma * normal(rng) + gm.x;
                let mut east = sigma * normal(rng) + gm.y;
                if let Some(w) = wild_points.get(self.next_wild)
                    && t >= w.t_s
                {
                    north += w.north_m;
                    east += w.east_m;
                    self.next_wild += 1;
                }
                let sigma_h = height_sigma_m.as_ref().map(|p| p.at(t));
                let down = sigma_h.map_or(0.0, |s| s * normal(rng));
                let true_pos = ecef_to_n_and_h(&r_sensor, &Ellipsoid::WGS84).ok()?;
                let c_en = c_en_from_n(&true_pos.n_eb_e);
                let r = r_sensor + c_en * Vec3::<N>::new(north, east, down);
                let fix = Position::from_ecef(&r).ok()?;
                MeasValue::Position {
                    n_e: fix.n_eb_e.into_vector(),
                    h: fix.h,
                    sigma_horizontal_m: sigma,
                    sigma_height_m: sigma_h,
                }
            }
            AidingModel::Depth { sigma_m, bias_m } => {
                let h = ecef_to_n_and_h(&r_sensor, &Ellipsoid::WGS84).ok()?.h;
                let s = sigma_m.at(t);
                MeasValue::Depth {
                    depth_m: -h + bias_m.at(t) + s * normal(rng),
                    sigma_m: s,
                }
            }
            AidingModel::Height { sigma_m, bias_m } => {
                let h = ecef_to_n_and_h(&r_sensor, &Ellipsoid::WGS84).ok()?.h;
                let s = sigma_m.at(t);
                MeasValue::Height {
                    h_m: h + bias_m.at(t) + s * normal(rng),
                    sigma_m: s,
                }
            }
            AidingModel::Dvl {
                sigma_mps,
                scale,
                bias_mps,
                misalignment,
                lock_loss,
            } => {
                if lock_loss.iter().any(|&(a, b)| t >= a && t < b) {
                    return None;
                }
                let v_sensor = truth.v_eb_b + truth.omega_eb_b().cross(&lever);
                let s = sigma_mps.at(t);
                let v = exp_so3(misalignment) * v_sensor.vector() * (1.0 + scale)
                    + bias_mps
                    + normal3(rng) * s;
                MeasValue::Dvl {
                    v_b: v,
                    sigma_mps: s,
                }
            }
            AidingModel::Heading {
                sigma_rad,
                bias_rad,
            } => {
                let heading = Euler::from_dcm(truth.nav_state().c_nb().matrix()).yaw;
                let s = sigma_rad.at(t);
                let m = heading + bias_rad.at(t) + s * normal(rng);
                MeasValue::Heading {
                    heading_rad: wrap_pi(m),
                    sigma_rad: s,
                }
            }
            AidingModel::Zupt { sigma_mps } => {
                if truth.v_eb_b.norm() > REST_SPEED_MPS
                    || truth.omega_eb_b().norm() > REST_RATE_RAD_S
                {
                    return None;
                }
                MeasValue::Zupt {
                    sigma_mps: sigma_mps.at(t),
                }
            }
            AidingModel::Velocity {
                sigma_mps,
                vertical_sigma_mps,
            } => {
                let nav = truth.nav_state();
                if crate::nvector::pole_distance_m(&nav.position().n_eb_e) < 10.0 {
                    return None;
                }
                let v_b = truth.v_eb_b + truth.omega_eb_b().cross(&lever);
                let v_n = nav.c_nb() * v_b;
                let (sh, sv) = (sigma_mps.at(t), vertical_sigma_mps.at(t));
                let noise = Vector3::new(sh * normal(rng), sh * normal(rng), sv * normal(rng));
                MeasValue::Velocity {
                    v_n: v_n.into_vector() + noise,
                    sigma_horizontal_mps: sh,
                    sigma_vertical_mps: sv,
                }
            }
            AidingModel::Nhc { sigma_mps } => {
                let s = sigma_mps.at(t);
                MeasValue::Nhc {
                    lateral_mps: s * normal(rng),
                    vertical_mps: s * normal(rng),
                    sigma_mps: s,
                }
            }
            AidingModel::Odometer { sigma_mps, scale } => {
                let v = truth.v_eb_b + truth.omega_eb_b().cross(&lever);
                let s = sigma_mps.at(t);
                MeasValue::Odometer {
                    speed_mps: (1.0 + scale) * v.get(0) + s * normal(rng),
                    sigma_mps: s,
                }
            }
            AidingModel::Zaru { sigma_rad_s } => {
                if truth.v_eb_b.norm() > REST_SPEED_MPS
                    || truth.omega_eb_b().norm() > REST_RATE_RAD_S
                {
                    return None;
                }
                let s = sigma_rad_s.at(t);
                MeasValue::Zaru {
                    omega_eb_b: normal3(rng) * s,
                    sigma_rad_s: s,
                }
            }
            AidingModel::Range { sigma_m, bias_m } => {
                let transponder = Vec3::<E>::from_vector(self.spec.info.transponder_e?);
                let s = sigma_m.at(t);
                MeasValue::Range {
                    range_m: (transponder - r_sensor).norm() + bias_m.at(t) + s * normal(rng),
                    sigma_m: s,
                }
            }
        })
    }
}
