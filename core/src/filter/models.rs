//! Measurement models: the predicted measurement at a navigation state and its Jacobian with
//! respect to the error state (`dp`, `dv`, `psi` in L, then IMU and sensor states).
//!
//! Lever arms: a sensor at `l_b` is at `r + c_lb l_b`; with the attitude error
//! `c_lb_true = (I + [psi x]) c_lb` its position error is `dp - [(c_lb l_b) x] psi`.

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use super::{ATT, Filter, POS, VEL, sensor_ecef};
use crate::dataset::records::{MeasValue, SensorKind};
use crate::frames::{E, Vec3};
use crate::nvector::Position;
use crate::rotation::{Euler, exp_so3, skew};
use crate::strapdown::NavState;

/// Why a measurement was refused before it reached the filter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Refusal {
    /// A value is NaN or infinite.
    NotFinite,
    /// A sigma is zero or negative.
    BadSigma,
    /// The value is physically absurd (e.g. a DVL speed of 1 km/s, a non-unit n-vector).
    Absurd,
    /// Not later than the previous measurement of the same sensor.
    NotMonotonic,
    /// Before the first IMU sample.
    BeforeImu,
    /// A range sensor without a known transponder position.
    UnknownTransponder,
    /// The sensor index is not in the dataset's sensor list.
    UnknownSensor,
    /// A heading where heading is undefined (within 10 m of a pole).
    HeadingAtPole,
    /// Rejected by the innovation gate.
    Gated,
}

impl Refusal {
    /// Short name for summaries.
    pub fn name(&self) -> &'static str {
        match self {
            Refusal::NotFinite => "not finite",
            Refusal::BadSigma => "sigma <= 0",
            Refusal::Absurd => "absurd value",
            Refusal::NotMonotonic => "non-monotonic or duplicate time",
            Refusal::BeforeImu => "before the first IMU sample",
            Refusal::UnknownTransponder => "unknown transponder",
            Refusal::UnknownSensor => "unknown sensor",
            Refusal::HeadingAtPole => "heading at a pole",
            Refusal::Gated => "wild point (gate)",
        }
    }
}

/// Model function type: predicted measurement and Jacobian at `(nav, est)`.
pub type ModelFn = Box<super::MeasurementFn<'static>>;

/// A measurement ready for the update.
pub struct Prepared {
    /// Measured values.
    pub z: DVector<f64>,
    /// Noise covariance.
    pub r: DMatrix<f64>,
    /// Indices of angle components.
    pub wrap: Vec<usize>,
    /// The model.
    pub model: ModelFn,
}

impl std::fmt::Debug for Prepared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Prepared").field("z", &self.z).finish()
    }
}

fn put3(h: &mut DMatrix<f64>, row: usize, col: usize, m: &Matrix3<f64>, rows: usize) {
    for i in 0..rows {
        for j in 0..3 {
            h[(row + i, col + j)] = m[(i, j)];
        }
    }
}

/// Validate a measurement and build its model. `sensor` indexes the filter's sensor list.
pub fn prepare(filter: &Filter, sensor: usize, value: &MeasValue) -> Result<Prepared, Refusal> {
    let cfg = filter.config();
    let sm = cfg.sensors.get(sensor).ok_or(Refusal::UnknownSensor)?;
    let n = filter.layout().n;
    let lever = sm.info.lever_arm_b;
    let bias = filter.layout().sensor_bias[sensor];
    let scale = filter.layout().sensor_scale[sensor];
    let sigma = |s: f64| -> Result<f64, Refusal> {
        if !s.is_finite() {
            return Err(Refusal::NotFinite);
        }
        if s <= 0.0 {
            return Err(Refusal::BadSigma);
        }
        Ok(sm.sigma_override.unwrap_or(s))
    };
    let finite = |x: &[f64]| x.iter().all(|v| v.is_finite());
    Ok(match *value {
        MeasValue::Position {
            n_e,
            h,
            sigma_horizontal_m,
            sigma_height_m,
        } => {
            if !finite(n_e.as_slice()) || !h.is_finite() {
                return Err(Refusal::NotFinite);
            }
            if (n_e.norm() - 1.0).abs() > 1e-6 {
                return Err(Refusal::Absurd);
            }
            let s_h = sigma(sigma_horizontal_m)?;
            let s_v = sigma_height_m.map(sigma).transpose()?;
            let fix = Position::from_n(n_e, h)
                .map_err(|_| Refusal::Absurd)?
                .ecef();
            let dim = if s_v.is_some() { 3 } else { 2 };
            let mut r = DMatrix::zeros(dim, dim);
            r[(0, 0)] = s_h * s_h;
            r[(1, 1)] = s_h * s_h;
            if let Some(s) = s_v {
                r[(2, 2)] = s * s;
            }
            // Measurement: the fix in the estimate's L, relative to the estimate; predicted:
            // the sensor's offset from the estimate (zero without a lever arm... plus the
            // offset of the evaluation point in iterations).
            let nav0 = *filter.nav();
            let model: ModelFn = Box::new(move |nav: &NavState, _est: &DVector<f64>| {
                let c_le = nav0.c_el.transpose();
                let pred = sensor_ecef(nav, &lever) - nav0.position().ecef();
                let pred_l = (c_le * pred).into_vector();
                let mut h = DMatrix::zeros(dim, n);
                let cl = nav.c_lb.matrix() * lever;
                put3(&mut h, 0, POS, &Matrix3::identity(), dim);
                put3(&mut h, 0, ATT, &(-skew(&cl)), dim);
                (
                    DVector::from_iterator(dim, pred_l.iter().take(dim).copied()),
                    h,
                )
            });
            let z_l = (nav0.c_el.transpose()
                * (Vec3::<E>::from_vector(fix.into_vector()) - nav0.position().ecef()))
            .into_vector();
            Prepared {
                z: DVector::from_iterator(dim, z_l.iter().take(dim).copied()),
                r,
                wrap: vec![],
                model,
            }
        }
        MeasValue::Depth { depth_m, sigma_m }
        | MeasValue::Height {
            h_m: depth_m,
            sigma_m,
        } => {
            if !depth_m.is_finite() {
                return Err(Refusal::NotFinite);
            }
            if depth_m.abs() > 1e8 {
                return Err(Refusal::Absurd);
            }
            let s = sigma(sigma_m)?;
            // Depth = -h_sensor (+ bias); height = h_sensor (+ bias). dp_z is down.
            let sign = if value.kind() == SensorKind::Depth {
                1.0
            } else {
                -1.0
            };
            let model: ModelFn = Box::new(move |nav: &NavState, est: &DVector<f64>| {
                let cl = nav.c_lb.matrix() * lever;
                let h_sensor = nav.h - cl.z;
                let b = bias.map_or(0.0, |o| est[o]);
                let mut h = DMatrix::zeros(1, n);
                h[(0, POS + 2)] = sign;
                let row = -skew(&cl);
                for j in 0..3 {
                    h[(0, ATT + j)] = sign * row[(2, j)];
                }
                if let Some(o) = bias {
                    h[(0, o)] = 1.0;
                }
                (DVector::from_element(1, -sign * h_sensor + b), h)
            });
            Prepared {
                z: DVector::from_element(1, depth_m),
                r: DMatrix::from_element(1, 1, s * s),
                wrap: vec![],
                model,
            }
        }
        MeasValue::Dvl { v_b, sigma_mps } => {
            if !finite(v_b.as_slice()) {
                return Err(Refusal::NotFinite);
            }
            if v_b.norm() > 100.0 {
                return Err(Refusal::Absurd);
            }
            let s = sigma(sigma_mps)?;
            let omega_ib_b = filter.omega_ib_b();
            let model: ModelFn = Box::new(move |nav: &NavState, est: &DVector<f64>| {
                let c_bl = nav.c_lb.matrix().transpose();
                let v = nav.v_eb_l.into_vector();
                let omega_ie_b = c_bl * crate::earth::earth_rate_l(&nav.c_el).into_vector();
                let omega_eb_b = omega_ib_b - omega_ie_b;
                let v_sensor = c_bl * v + omega_eb_b.cross(&lever);
                let k = scale.map_or(0.0, |o| est[o]);
                let b = bias.map_or_else(Vector3::zeros, |o| {
                    Vector3::new(est[o], est[o + 1], est[o + 2])
                });
                let pred = v_sensor * (1.0 + k) + b;
                let mut h = DMatrix::zeros(3, n);
                put3(&mut h, 0, VEL, &(c_bl * (1.0 + k)), 3);
                put3(&mut h, 0, ATT, &(c_bl * skew(&v) * (1.0 + k)), 3);
                if let Some(o) = scale {
                    for i in 0..3 {
                        h[(i, o)] = v_sensor[i];
                    }
                }
                if let Some(o) = bias {
                    put3(&mut h, 0, o, &Matrix3::identity(), 3);
                }
                (DVector::from_column_slice(pred.as_slice()), h)
            });
            Prepared {
                z: DVector::from_column_slice(v_b.as_slice()),
                r: DMatrix::identity(3, 3) * (s * s),
                wrap: vec![],
                model,
            }
        }
        MeasValue::Heading {
            heading_rad,
            sigma_rad,
        } => {
            if !heading_rad.is_finite() {
                return Err(Refusal::NotFinite);
            }
            let s = sigma(sigma_rad)?;
            // Heading is undefined at the poles: refuse within 10 m of one.
            let nz = crate::nvector::n_from_c_el(&filter.nav().c_el).get(2);
            if (1.0 - nz.abs()) * 6.4e6 < 10.0 {
                return Err(Refusal::HeadingAtPole);
            }
            let model: ModelFn = Box::new(move |nav: &NavState, est: &DVector<f64>| {
                let c_nl = *nav.c_nl().matrix();
                let yaw = |psi: &Vector3<f64>| {
                    Euler::from_dcm(&(c_nl * exp_so3(psi) * nav.c_lb.matrix())).yaw
                };
                let y0 = yaw(&Vector3::zeros());
                let b = bias.map_or(0.0, |o| est[o]);
                let mut h = DMatrix::zeros(1, n);
                let eps = 1e-6;
                for j in 0..3 {
                    let mut d = Vector3::zeros();
                    d[j] = eps;
                    h[(0, ATT + j)] =
                        crate::sim::sensors::wrap_pi(yaw(&d) - yaw(&-d)) / (2.0 * eps);
                }
                if let Some(o) = bias {
                    h[(0, o)] = 1.0;
                }
                (DVector::from_element(1, y0 + b), h)
            });
            Prepared {
                z: DVector::from_element(1, heading_rad),
                r: DMatrix::from_element(1, 1, s * s),
                wrap: vec![0],
                model,
            }
        }
        MeasValue::Zupt { sigma_mps } => {
            let s = sigma(sigma_mps)?;
            let model: ModelFn = Box::new(move |nav: &NavState, _est: &DVector<f64>| {
                let mut h = DMatrix::zeros(3, n);
                put3(&mut h, 0, VEL, &Matrix3::identity(), 3);
                (
                    DVector::from_column_slice(nav.v_eb_l.vector().as_slice()),
                    h,
                )
            });
            Prepared {
                z: DVector::zeros(3),
                r: DMatrix::identity(3, 3) * (s * s),
                wrap: vec![],
                model,
            }
        }
        MeasValue::Range { range_m, sigma_m } => {
            if !range_m.is_finite() {
                return Err(Refusal::NotFinite);
            }
            if !(0.0..1e8).contains(&range_m) {
                return Err(Refusal::Absurd);
            }
            let s = sigma(sigma_m)?;
            let transponder = sm.info.transponder_e.ok_or(Refusal::UnknownTransponder)?;
            let model: ModelFn = Box::new(move |nav: &NavState, est: &DVector<f64>| {
                let r_s = sensor_ecef(nav, &lever);
                let d_e = Vec3::<E>::from_vector(transponder) - r_s;
                let range = d_e.norm();
                let u_l = (nav.c_el.transpose() * d_e).into_vector() / range.max(1e-9);
                let cl = nav.c_lb.matrix() * lever;
                let mut h = DMatrix::zeros(1, n);
                for j in 0..3 {
                    h[(0, POS + j)] = -u_l[j];
                }
                // d range / d psi = -u^T (-[cl x]) = u^T [cl x]
                let row = u_l.transpose() * skew(&cl);
                for j in 0..3 {
                    h[(0, ATT + j)] = row[j];
                }
                let b = bias.map_or(0.0, |o| est[o]);
                if let Some(o) = bias {
                    h[(0, o)] = 1.0;
                }
                (DVector::from_element(1, range + b), h)
            });
            Prepared {
                z: DVector::from_element(1, range_m),
                r: DMatrix::from_element(1, 1, s * s),
                wrap: vec![],
                model,
            }
        }
    })
}
