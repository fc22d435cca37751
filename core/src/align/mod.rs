//! Initial alignment from recorded data: the initial position, velocity and attitude at an
//! alignment epoch, each with a sigma derived from the data and the stated sensor and vehicle
//! figures (none fixed in the code). The estimator starts at that epoch, after the data the
//! alignment used, so nothing is counted twice.
//!
//! **At rest, with a gyro good enough** (gyrocompassing): the rest at the start is found from
//! blocks whose mean specific force and rate stay near the running mean, and checked against
//! the fixes (steady straight motion looks like rest to an IMU: a least-squares fix velocity
//! above 0.05 m/s and 5 sigma means motion). Level from the mean specific force,
//! `roll = atan2(-f_y, -f_z)`, `pitch = atan2(f_x, |f_yz|)`, sigma from the accelerometer bias
//! and noise over the rest; heading from the levelled mean rate, `heading = atan2(-w_y, w_x)`,
//! sigma `sqrt(sigma_w^2 / (Omega cos lat)^2 + (tan(lat) sigma_level)^2)` with
//! `sigma_w^2 = b_g^2 + arw^2 / T`, used when at most the configured limit (so never at a pole,
//! nor with a MEMS gyro). Position: the mean of the fixes over the rest minus the lever arm;
//! velocity zero, with the least-squares rate sigma of those fixes. Epoch: the end of the rest.
//!
//! **Otherwise (in motion, or a rest the gyro cannot compass)**: a least-squares fit of the
//! state at the epoch `t_a` (the first IMU epoch at or after the last fix of a window) to the
//! window's fixes through the IMU. With unknowns `x = [r_a, v_a, phi, b_a, b_g]` (position and
//! velocity in a local-level frame T at the first fix, the attitude `C_Tb(t_a) = exp([phi x])
//! C0`, the accelerometer and gyro biases), the IMU is integrated backwards from `t_a`:
//! `C(t) = exp([omega_ie dt x]) C(t + dt) exp(-[(dtheta - b_g dt) x])`,
//! `v(t) = v(t + dt) - C dv_b - (g - 2 omega_ie x v) dt`, `r(t) = r(t + dt) - (v(t) + v(t + dt))
//! dt / 2`, and the residuals are
//! - each fix (at the antenna): `p_i - (r(t_i) + C(t_i) l_b)`, sigma the fix's own;
//! - for a land vehicle ([`AlignSettings::nhc_sigma_mps`]): the body's lateral and vertical
//!   velocity `(C(t_i)^T v(t_i))_{y,z}`, sigma that vehicle figure (the heading from the course);
//! - the accelerometer and gyro biases against their prior sigmas.
//!
//! Gauss-Newton on central differences of this model gives the estimate and the covariance
//! `(J^T J)^-1` of the whitened residuals, scaled by the a-posteriori variance factor
//! `chi^2 / dof` when that exceeds 1 (the data disagree with the stated sigmas). The
//! accelerometer and gyro noise over the window are left out of the fit (for the IMUs here
//! their effect over a window is far below the fixes'). The window starts at the first fix and grows
//! (by its initial length) until the heading sigma is at most the configured limit; the fit is
//! started from headings 60 deg apart and the best (forward-moving) solution kept. All of it
//! works in the wander-azimuth frame of the first fix, so at a pole too.

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use crate::dataset::records::{ImuSample, MeasValue, Record};
use crate::earth::{OMEGA_IE, earth_rate_l, normal_gravity, sin_lat_of};
use crate::frames::{B, E, L, Rot, Vec3};
use crate::nvector::{Position, c_el_from_n_and_wander};
use crate::rotation::exp_so3;
use crate::strapdown::NavState;

mod motion;

use motion::*;

/// What the alignment may assume about the IMU and the vehicle, and how it detects rest.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AlignSettings {
    /// Block length for rest detection [s].
    pub block_s: f64,
    /// A block is at rest while its mean specific force is within this of the running mean
    /// [m/s^2].
    pub static_accel_tol_mps2: f64,
    /// ... and its mean rate within this of the running mean [rad/s].
    pub static_gyro_tol_rad_s: f64,
    /// Shortest rest that counts [s].
    pub min_static_s: f64,
    /// Longest rest used (later samples are not needed) [s].
    pub max_static_s: f64,
    /// Gyro bias sigma [rad/s] (random constant plus slow drift).
    pub gyro_bias_sigma_rad_s: f64,
    /// Gyro angle random walk [rad/sqrt(s)].
    pub gyro_arw_rad_per_sqrt_s: f64,
    /// Accelerometer bias sigma [m/s^2].
    pub accel_bias_sigma_mps2: f64,
    /// Accelerometer velocity random walk [m/s/sqrt(s)].
    pub accel_vrw_mps_per_sqrt_s: f64,
    /// Gyrocompassing is used when its heading sigma is at most this [rad].
    pub max_gyrocompass_sigma_rad: f64,
    /// Initial length of the in-motion window, and its growth step [s].
    pub window_s: f64,
    /// Longest in-motion window [s].
    pub max_window_s: f64,
    /// The in-motion window grows until the heading sigma is at most this [rad].
    pub max_heading_sigma_rad: f64,
    /// A land vehicle's lateral and vertical velocity in its body axes (1 sigma; sideslip and
    /// climb relative to its own axes) [m/s]; `None`: not a land vehicle, the heading must come
    /// from the accelerations the fixes show.
    pub nhc_sigma_mps: Option<f64>,
}

impl Default for AlignSettings {
    fn default() -> Self {
        Self {
            block_s: 0.2,
            static_accel_tol_mps2: 0.05,
            static_gyro_tol_rad_s: 0.2_f64.to_radians(),
            min_static_s: 2.0,
            max_static_s: 300.0,
            gyro_bias_sigma_rad_s: 10.0_f64.to_radians() / 3600.0,
            gyro_arw_rad_per_sqrt_s: 0.5_f64.to_radians() / 60.0,
            accel_bias_sigma_mps2: 0.01,
            accel_vrw_mps_per_sqrt_s: 0.1 / 60.0,
            max_gyrocompass_sigma_rad: 5.0_f64.to_radians(),
            window_s: 10.0,
            max_window_s: 120.0,
            max_heading_sigma_rad: 5.0_f64.to_radians(),
            nhc_sigma_mps: None,
        }
    }
}

/// Where the roll and pitch came from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LevelSource {
    /// The mean specific force over a rest of this length [s].
    Rest {
        /// Length of the rest used [s].
        duration_s: f64,
    },
    /// The least-squares fit of the fixes through the IMU over a window.
    Fit {
        /// Length of the window [s].
        window_s: f64,
    },
}

/// Where the heading came from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HeadingSource {
    /// The Earth rate measured at rest.
    Gyrocompass {
        /// Length of the rest used [s].
        duration_s: f64,
    },
    /// The least-squares fit over a window: accelerations and turns seen by both the fixes and
    /// the IMU, and for a land vehicle its course.
    Fit {
        /// Length of the window [s].
        window_s: f64,
        /// Fixes in it.
        fixes: usize,
        /// Whether the land-vehicle constraint was used.
        course: bool,
        /// The gyrocompass sigma that was too large, if there was a rest [rad].
        gyrocompass_sigma_rad: Option<f64>,
    },
}

/// The initial state found from the data.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Alignment {
    /// The state at the alignment epoch (where the estimator starts).
    pub nav: NavState,
    /// Epoch [s]: the estimator starts here; the data up to it were used by the alignment.
    pub t: f64,
    /// Roll [rad].
    pub roll: f64,
    /// Pitch [rad].
    pub pitch: f64,
    /// Heading [rad].
    pub heading: f64,
    /// Sigma of roll and of pitch (the larger) [rad].
    pub level_sigma_rad: f64,
    /// Sigma of the attitude about the two horizontal axes and down of the local-level frame
    /// (the error-state psi's axes) [rad].
    pub att_sigma_rad: [f64; 3],
    /// Sigma of the heading [rad].
    pub heading_sigma_rad: f64,
    /// Sigma of the position, two horizontal axes and down [m].
    pub pos_sigma_m: [f64; 3],
    /// Sigma of the velocity, two horizontal axes and down [m/s].
    pub vel_sigma_mps: [f64; 3],
    /// How the level was found.
    pub level: LevelSource,
    /// How the heading was found.
    pub heading_source: HeadingSource,
    /// Latitude, longitude [rad], height [m].
    pub llh: [f64; 3],
    /// North, east, down velocity [m/s].
    pub vel: [f64; 3],
    /// The fit's chi-square per degree of freedom (1 when the data match their sigmas; the
    /// sigmas are scaled by its root when above 1), NaN at rest.
    pub chi2_per_dof: f64,
}

impl Alignment {
    #[allow(clippy::too_many_arguments)]
    fn from_nav(
        nav: NavState,
        att_sigma_rad: [f64; 3],
        pos_sigma_m: [f64; 3],
        vel_sigma_mps: [f64; 3],
        level: LevelSource,
        heading_source: HeadingSource,
        chi2_per_dof: f64,
    ) -> Self {
        let e = nav.euler_nb();
        let (lat, lon) = nav.position().lat_lon();
        let v = nav.v_eb_n();
        Self {
            t: nav.t,
            nav,
            roll: e.roll,
            pitch: e.pitch,
            heading: e.yaw,
            level_sigma_rad: att_sigma_rad[0].max(att_sigma_rad[1]),
            heading_sigma_rad: att_sigma_rad[2],
            att_sigma_rad,
            pos_sigma_m,
            vel_sigma_mps,
            level,
            heading_source,
            llh: [lat, lon, nav.h],
            vel: [v.get(0), v.get(1), v.get(2)],
            chi2_per_dof,
        }
    }

    /// One line: the epoch, the angles, their sigmas and their sources.
    pub fn describe(&self) -> String {
        let d = f64::to_degrees;
        let level = match self.level {
            LevelSource::Rest { duration_s } => format!("levelled over a {duration_s:.1} s rest"),
            LevelSource::Fit { window_s } => {
                format!("fitted to the fixes over {window_s:.1} s")
            }
        };
        let heading = match self.heading_source {
            HeadingSource::Gyrocompass { duration_s } => {
                format!("heading by gyrocompassing over {duration_s:.1} s")
            }
            HeadingSource::Fit {
                window_s,
                fixes,
                course,
                gyrocompass_sigma_rad,
            } => format!(
                "heading fitted to {fixes} fixes over {window_s:.1} s{}{}",
                if course {
                    " with the land-vehicle constraint"
                } else {
                    ""
                },
                gyrocompass_sigma_rad.map_or(String::new(), |s| format!(
                    " (gyrocompassing would give {:.1} deg sigma)",
                    d(s)
                ))
            ),
        };
        format!(
            "at t = {:.3} s: roll {:.2} deg, pitch {:.2} deg (sigma {:.3} deg, {level}), heading {:.2} deg (sigma {:.3} deg, {heading}); position sigma {:.2}/{:.2}/{:.2} m, velocity sigma {:.3}/{:.3}/{:.3} m/s{}",
            self.t,
            d(self.roll),
            d(self.pitch),
            d(self.level_sigma_rad),
            d(self.heading),
            d(self.heading_sigma_rad),
            self.pos_sigma_m[0],
            self.pos_sigma_m[1],
            self.pos_sigma_m[2],
            self.vel_sigma_mps[0],
            self.vel_sigma_mps[1],
            self.vel_sigma_mps[2],
            if self.chi2_per_dof.is_finite() {
                format!(", fit chi^2/dof {:.2}", self.chi2_per_dof)
            } else {
                String::new()
            }
        )
    }
}

/// Why no alignment could be found.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum AlignError {
    /// No IMU samples.
    #[error("no IMU samples to align with")]
    NoImu,
    /// No position fix (the start position is needed).
    #[error("no position fix: the alignment needs the start position")]
    NoFix,
    /// Neither gyrocompassing nor motion gives a heading.
    #[error(
        "no heading: {0}; give a longer rest for gyrocompassing, motion (accelerations or turns), or for a land vehicle its constraint (--align-nhc-sigma-mps)"
    )]
    NoHeading(String),
    /// The specific force is not close to gravity: the IMU data are not in m/s^2 or are broken.
    #[error(
        "mean specific force {0:.3} m/s^2 over the levelling interval is not near 9.8 m/s^2 (wrong units or axes?)"
    )]
    NotGravity(f64),
    /// The fit failed: it did not converge, or its solutions are not a vehicle's.
    #[error("the in-motion fit failed: {0}")]
    NoFit(String),
}

/// A position fix as the alignment uses it.
#[derive(Clone, Copy, Debug)]
struct Fix {
    t: f64,
    r_e: Vec3<E>,
    sigma_h: f64,
    sigma_v: Option<f64>,
}

/// Align from a record stream (IMU samples and position fixes in time order); `lever_b` is the
/// position sensor's lever arm in the body axes [m].
pub fn align(
    records: &[Record],
    lever_b: &Vector3<f64>,
    s: &AlignSettings,
) -> Result<Alignment, AlignError> {
    let imu: Vec<ImuSample> = records
        .iter()
        .filter_map(|r| match r {
            Record::Imu(i) => Some(*i),
            _ => None,
        })
        .collect();
    let mut fixes: Vec<Fix> = records
        .iter()
        .filter_map(|r| match r {
            Record::Measurement(m) => match m.value {
                MeasValue::Position {
                    n_e,
                    h,
                    sigma_horizontal_m,
                    sigma_height_m,
                } => Position::from_n(n_e, h).ok().map(|p| Fix {
                    t: m.t,
                    r_e: p.ecef(),
                    sigma_h: sigma_horizontal_m,
                    sigma_v: sigma_height_m,
                }),
                _ => None,
            },
            _ => None,
        })
        .collect();
    fixes.sort_by(|a, b| a.t.total_cmp(&b.t));
    let first = imu.first().ok_or(AlignError::NoImu)?;
    let t0 = first.t - first.inc.dt;
    fixes.retain(|f| f.t >= t0);
    let fix0 = *fixes.first().ok_or(AlignError::NoFix)?;
    let pos0 = Position::from_ecef(&fix0.r_e).map_err(|_| AlignError::NoFix)?;
    // The local-level frame T of the first fix (wander azimuth, nonsingular at the poles).
    let c_et = c_el_from_n_and_wander(&pos0.n_eb_e, 0.0);
    let g = normal_gravity(sin_lat_of(&c_et), pos0.h);

    // Rest detection, checked against the fixes.
    let rest_end = rest_length(&imu, t0, s);
    let steady = moving(&fixes, &c_et, rest_end);
    let rest = (rest_end - t0 >= s.min_static_s && !steady).then_some(rest_end - t0);
    let mut gyro_sigma = None;
    if let Some(tr) = rest {
        let (sum_dv, sum_dth, span) = imu.iter().take_while(|i| i.t <= rest_end + 1e-9).fold(
            (Vector3::zeros(), Vector3::zeros(), 0.0),
            |(v, w, t), i| {
                (
                    v + i.inc.dv_ib_b.vector(),
                    w + i.inc.dtheta_ib_b.vector(),
                    t + i.inc.dt,
                )
            },
        );
        let f = sum_dv / span;
        let w = sum_dth / span;
        if !(9.0..=10.6).contains(&f.norm()) {
            return Err(AlignError::NotGravity(f.norm()));
        }
        let (roll, pitch) = level_from_specific_force(&f);
        let level_sigma =
            (s.accel_bias_sigma_mps2.powi(2) + s.accel_vrw_mps_per_sqrt_s.powi(2) / tr).sqrt()
                / f.norm();
        let lat = sin_lat_of(&c_et).asin();
        let horiz = OMEGA_IE * lat.cos();
        let sw2 = s.gyro_bias_sigma_rad_s.powi(2) + s.gyro_arw_rad_per_sqrt_s.powi(2) / tr;
        let sigma = (sw2 / (horiz * horiz) + (lat.tan() * level_sigma).powi(2)).sqrt();
        if sigma <= s.max_gyrocompass_sigma_rad && horiz > 0.0 {
            // Body to level frame (heading-free): C_hb = R_y(pitch) R_x(roll).
            let c_hb = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), pitch).into_inner()
                * nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), roll).into_inner();
            let wh = c_hb * w;
            let heading = (-wh.y).atan2(wh.x);
            return Ok(at_rest(
                &imu,
                &fixes,
                lever_b,
                rest_end,
                tr,
                roll,
                pitch,
                heading,
                level_sigma,
                sigma,
            ));
        }
        gyro_sigma = Some(if sigma.is_finite() { sigma } else { f64::MAX });
    }

    // In motion: the fit over a growing window.
    let mut window = s.window_s.max(1.0);
    loop {
        let end = t0 + window;
        let in_window: Vec<Fix> = fixes.iter().copied().filter(|f| f.t <= end).collect();
        let last_imu = imu.last().map_or(t0, |i| i.t);
        if in_window.len() >= 3 {
            let fit = fit_window(&imu, &in_window, &c_et, g, lever_b, s)?;
            let done = fit.heading_sigma <= s.max_heading_sigma_rad;
            if done || window >= s.max_window_s || end >= last_imu {
                if !done {
                    return Err(AlignError::NoHeading(format!(
                        "over {window:.0} s of data ({} fixes) the heading sigma is {:.1} deg, above the {:.1} deg the alignment accepts{}",
                        in_window.len(),
                        fit.heading_sigma.to_degrees(),
                        s.max_heading_sigma_rad.to_degrees(),
                        gyro_sigma.map_or(String::new(), |g| if g.to_degrees() <= 180.0 {
                            format!(
                                "; gyrocompassing over the rest would give {:.1} deg",
                                g.to_degrees()
                            )
                        } else {
                            // Near a pole the Earth's rate has no horizontal part to point
                            // north with (its sigma was printed as 2.6e8 deg).
                            "; gyrocompassing over the rest cannot give it (no horizontal Earth rate: near a pole, or too short or noisy a rest); give the start instead (--initial-t-s, --initial-llh-deg-m, --initial-v-n-mps, --initial-rph-deg)".to_owned()
                        })
                    )));
                }
                return Ok(Alignment::from_nav(
                    fit.nav,
                    fit.att_sigma.into(),
                    fit.pos_sigma,
                    fit.vel_sigma,
                    LevelSource::Fit { window_s: window },
                    HeadingSource::Fit {
                        window_s: window,
                        fixes: in_window.len(),
                        course: s.nhc_sigma_mps.is_some(),
                        gyrocompass_sigma_rad: gyro_sigma,
                    },
                    fit.chi2_per_dof,
                ));
            }
        } else if window >= s.max_window_s || end >= last_imu {
            return Err(AlignError::NoHeading(format!(
                "only {} fixes in the first {window:.0} s",
                in_window.len()
            )));
        }
        window += s.window_s.max(1.0);
    }
}

/// The alignment at the end of a rest (gyrocompassing).
#[allow(clippy::too_many_arguments)]
fn at_rest(
    imu: &[ImuSample],
    fixes: &[Fix],
    lever_b: &Vector3<f64>,
    rest_end: f64,
    rest_s: f64,
    roll: f64,
    pitch: f64,
    heading: f64,
    level_sigma: f64,
    heading_sigma: f64,
) -> Alignment {
    let t_a = imu
        .iter()
        .find(|i| i.t >= rest_end - 1e-9)
        .map_or(rest_end, |i| i.t);
    let during: Vec<&Fix> = fixes.iter().filter(|f| f.t <= t_a + 1e-9).collect();
    let n = during.len().max(1) as f64;
    let mean_e = during
        .iter()
        .fold(Vector3::zeros(), |a, f| a + f.r_e.vector())
        / n;
    let p = Position::from_ecef(&Vec3::from_vector(mean_e)).expect("a fix position");
    let euler = crate::rotation::Euler {
        roll,
        pitch,
        yaw: heading,
    };
    let mut nav = NavState::new(t_a, p, Vec3::zeros(), euler, 0.0);
    // The fixes are at the antenna: the body origin is `C_eb l` away.
    let r = nav.r_eb_e() - nav.c_eb() * Vec3::<B>::from_vector(*lever_b);
    let p = Position::from_ecef(&r).expect("a position");
    nav = NavState::new(t_a, p, Vec3::zeros(), euler, 0.0);
    let sh = during.iter().map(|f| f.sigma_h).fold(0.0, f64::max);
    let sv = during
        .iter()
        .filter_map(|f| f.sigma_v)
        .fold(f64::NAN, f64::max);
    // The lever arm rotated with an attitude error: |l| sigma_att in each axis, at most.
    let lev = lever_b.norm() * level_sigma.max(heading_sigma);
    let span: f64 = during
        .iter()
        .map(|f| (f.t - t_a).powi(2))
        .sum::<f64>()
        .max(1e-6);
    let sig_v = sh / span.sqrt();
    Alignment::from_nav(
        nav,
        [level_sigma, level_sigma, heading_sigma],
        [
            (sh * sh / n + lev * lev).sqrt(),
            (sh * sh / n + lev * lev).sqrt(),
            if sv.is_finite() {
                (sv * sv / n + lev * lev).sqrt()
            } else {
                100.0
            },
        ],
        [sig_v, sig_v, sig_v],
        LevelSource::Rest { duration_s: rest_s },
        HeadingSource::Gyrocompass { duration_s: rest_s },
        f64::NAN,
    )
}

/// Roll and pitch [rad] of a vehicle at rest whose accelerometers read the specific force `f`
/// (body forward-right-down; the reaction to gravity points up, so level is `f = (0, 0, -g)`).
pub fn level_from_specific_force(f: &Vector3<f64>) -> (f64, f64) {
    ((-f.y).atan2(-f.z), f.x.atan2(f.y.hypot(f.z)))
}

/// Whether the fixes up to `until` show motion: the least-squares velocity of the fixes is
/// above 0.05 m/s and five times its own sigma.
fn moving(fixes: &[Fix], c_et: &Rot<E, L>, until: f64) -> bool {
    let r0 = fixes[0].r_e;
    let pts: Vec<(f64, Vector3<f64>)> = fixes
        .iter()
        .take_while(|x| x.t <= until)
        .map(|x| (x.t, (c_et.transpose() * (x.r_e - r0)).into_vector()))
        .collect();
    if pts.len() < 3 {
        return false;
    }
    let (v, sigma_v) = ls_rate(&pts, fixes[0].sigma_h);
    let speed = v.xy().norm();
    speed > 0.05 && speed > 5.0 * sigma_v
}

/// Least-squares rate of change of points `(t, p)` and its sigma per axis for points of
/// independent noise `sigma` (zero rate for fewer than two distinct times).
fn ls_rate(pts: &[(f64, Vector3<f64>)], sigma: f64) -> (Vector3<f64>, f64) {
    let n = pts.len() as f64;
    let tm = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let pm = pts.iter().map(|p| p.1).sum::<Vector3<f64>>() / n;
    let stt: f64 = pts.iter().map(|p| (p.0 - tm).powi(2)).sum();
    if stt <= 0.0 {
        return (Vector3::zeros(), f64::INFINITY);
    }
    let v = pts
        .iter()
        .map(|p| (p.1 - pm) * (p.0 - tm))
        .sum::<Vector3<f64>>()
        / stt;
    (v, sigma / stt.sqrt())
}

/// End time of the rest at the start (`t0` when there is none).
fn rest_length(imu: &[ImuSample], t0: f64, s: &AlignSettings) -> f64 {
    let mut end = t0;
    let (mut sum_f, mut sum_w, mut n) = (Vector3::zeros(), Vector3::zeros(), 0usize);
    let mut i = 0;
    while i < imu.len() && end - t0 < s.max_static_s {
        let block_end = end + s.block_s;
        let (mut bf, mut bw, mut bt, mut bn) = (Vector3::zeros(), Vector3::zeros(), 0.0, 0usize);
        let mut j = i;
        while j < imu.len() && imu[j].t <= block_end + 1e-9 {
            bf += imu[j].inc.dv_ib_b.vector();
            bw += imu[j].inc.dtheta_ib_b.vector();
            bt += imu[j].inc.dt;
            bn += 1;
            j += 1;
        }
        if bn == 0 || bt <= 0.0 {
            break;
        }
        let (mf, mw) = (bf / bt, bw / bt);
        if n > 0 {
            let (rf, rw) = (sum_f / n as f64, sum_w / n as f64);
            if (mf - rf).norm() > s.static_accel_tol_mps2
                || (mw - rw).norm() > s.static_gyro_tol_rad_s
            {
                break;
            }
        }
        sum_f += mf;
        sum_w += mw;
        n += 1;
        end = imu[j - 1].t;
        i = j;
    }
    end
}
