//! Initial alignment from recorded data, so that no initial attitude has to be guessed.
//!
//! Three steps, each chosen from what the data allows and reported with its sigma:
//!
//! - **Levelling.** Roll and pitch from the mean specific force: at rest (or in steady
//!   motion) `f_b = -g_b`, so `roll = atan2(-f_y, -f_z)`, `pitch = atan2(f_x, |f_yz|)`. The
//!   average runs over the stationary interval at the start when there is one (found from the
//!   data: blocks whose mean specific force and rate stay within tolerances of the running
//!   mean), otherwise over the first second, assuming steady motion (larger sigma).
//! - **Gyrocompassing**, where the IMU allows it: at rest the gyros measure the Earth rate,
//!   whose horizontal part `Omega cos(lat)` points north. With the rate levelled,
//!   `heading = atan2(-w_y, w_x)`. Its sigma is
//!   `sqrt(sigma_w^2 / (Omega cos lat)^2 + (tan(lat) sigma_level)^2)` with
//!   `sigma_w^2 = gyro_bias^2 + arw^2 / T`; when it exceeds the configured limit (a low-grade
//!   IMU, a short rest, or a latitude near a pole where the horizontal Earth rate vanishes) the
//!   heading comes from motion instead.
//! - **In-motion heading** from position fixes: the course over the first displacement of at
//!   least `motion_min_distance_m` after the rest, carried back to the start with the
//!   integrated rate about the down axis. It assumes the vehicle moves forward (no sideslip),
//!   so its sigma is large (the filter then converges with it).
//!
//! The alignment epoch is the start of the first IMU interval; the position is the first fix,
//! the velocity zero at rest or the first fixes' displacement rate otherwise.

use crate::dataset::records::{MeasValue, Record};
use crate::earth::Ellipsoid;
use crate::earth::OMEGA_IE;
use crate::frames::Vec3;
use crate::nvector::{delta_n, lat_lon_from_n};
use nalgebra::Vector3;

/// What the alignment may assume about the IMU and how it detects rest and motion.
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
    /// Shortest displacement that defines the course for the in-motion heading [m] (at least
    /// twenty times the fixes' sigma is used).
    pub motion_min_distance_m: f64,
    /// Sigma given to an in-motion heading (sideslip, the course's noise) [rad].
    pub motion_heading_sigma_rad: f64,
    /// Level sigma when there is no rest and the level assumes steady motion [rad].
    pub motion_level_sigma_rad: f64,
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
            motion_min_distance_m: 2.0,
            motion_heading_sigma_rad: 30.0_f64.to_radians(),
            motion_level_sigma_rad: 2.0_f64.to_radians(),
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
    /// The mean specific force at the start, assuming steady motion: over the interval the
    /// IMU sees as steady (straight, constant speed) or the first second.
    SteadyMotion {
        /// Length of the interval [s].
        duration_s: f64,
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
    /// The course of the first displacement, carried back to the start with the gyros.
    Motion {
        /// Time the course was complete [s].
        t_course: f64,
        /// The displacement [m].
        distance_m: f64,
        /// Heading change integrated from the start to `t_course` [rad] (for the report).
        turned_rad: f64,
        /// The gyrocompass sigma that was too large, if there was a rest [rad].
        gyrocompass_sigma_rad: Option<f64>,
    },
}

/// The initial state found from the data.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Alignment {
    /// Epoch [s] (start of the first IMU interval).
    pub t: f64,
    /// Roll [rad].
    pub roll: f64,
    /// Pitch [rad].
    pub pitch: f64,
    /// Heading [rad].
    pub heading: f64,
    /// Sigma of roll and of pitch [rad].
    pub level_sigma_rad: f64,
    /// Sigma of the heading [rad].
    pub heading_sigma_rad: f64,
    /// How the level was found.
    pub level: LevelSource,
    /// How the heading was found.
    pub heading_source: HeadingSource,
    /// Latitude, longitude [rad], height [m].
    pub llh: [f64; 3],
    /// North, east, down velocity [m/s].
    pub vel: [f64; 3],
}

impl Alignment {
    /// One line: the angles, their sigmas and their sources.
    pub fn describe(&self) -> String {
        let d = f64::to_degrees;
        let level = match self.level {
            LevelSource::Rest { duration_s } => format!("levelled over a {duration_s:.1} s rest"),
            LevelSource::SteadyMotion { duration_s } => {
                format!("levelled over {duration_s:.1} s of steady motion (no rest)")
            }
        };
        let heading = match self.heading_source {
            HeadingSource::Gyrocompass { duration_s } => {
                format!("heading by gyrocompassing over {duration_s:.1} s")
            }
            HeadingSource::Motion {
                t_course,
                distance_m,
                turned_rad,
                gyrocompass_sigma_rad,
            } => format!(
                "heading from the course over {distance_m:.1} m at t = {t_course:.1} s, {:.1} deg turned since the start{}",
                d(turned_rad),
                gyrocompass_sigma_rad.map_or(String::new(), |s| format!(
                    " (gyrocompassing would give {:.1} deg sigma)",
                    d(s)
                ))
            ),
        };
        format!(
            "roll {:.2} deg, pitch {:.2} deg (sigma {:.2} deg, {level}), heading {:.2} deg (sigma {:.2} deg, {heading})",
            d(self.roll),
            d(self.pitch),
            d(self.level_sigma_rad),
            d(self.heading),
            d(self.heading_sigma_rad),
        )
    }
}

/// Why no alignment could be found.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum AlignError {
    /// No IMU samples.
    #[error("no IMU samples to align with")]
    NoImu,
    /// No position fix (the latitude and the start position are needed).
    #[error("no position fix: the alignment needs the start position")]
    NoFix,
    /// Neither gyrocompassing nor motion gives a heading.
    #[error(
        "no heading: {0}; give a longer rest for gyrocompassing or motion of at least the configured distance"
    )]
    NoHeading(String),
    /// The specific force is not close to gravity: the IMU data are not in m/s^2 or are broken.
    #[error(
        "mean specific force {0:.3} m/s^2 over the levelling interval is not near 9.8 m/s^2 (wrong units or axes?)"
    )]
    NotGravity(f64),
}

/// A position fix as the alignment uses it.
#[derive(Clone, Copy, Debug)]
struct Fix {
    t: f64,
    n: Vector3<f64>,
    h: f64,
    sigma: f64,
}

/// Align from a record stream (IMU samples and position fixes in time order).
pub fn align(records: &[Record], s: &AlignSettings) -> Result<Alignment, AlignError> {
    let imu: Vec<_> = records
        .iter()
        .filter_map(|r| match r {
            Record::Imu(i) => Some(*i),
            _ => None,
        })
        .collect();
    let fixes: Vec<Fix> = records
        .iter()
        .filter_map(|r| match r {
            Record::Measurement(m) => match m.value {
                MeasValue::Position {
                    n_e,
                    h,
                    sigma_horizontal_m,
                    ..
                } => Some(Fix {
                    t: m.t,
                    n: n_e,
                    h,
                    sigma: sigma_horizontal_m,
                }),
                _ => None,
            },
            _ => None,
        })
        .collect();
    let first = imu.first().ok_or(AlignError::NoImu)?;
    let t0 = first.t - first.inc.dt;
    let fix0 = *fixes.first().ok_or(AlignError::NoFix)?;
    let (lat, lon) = lat_lon_from_n(&Vec3::from_vector(fix0.n));

    // Rest detection: blocks of block_s whose mean specific force and rate stay near the
    // running mean since the start.
    let rest_end = rest_length(&imu, t0, s);
    // Steady straight motion looks like a rest to the IMU; the fixes tell them apart.
    let steady = moving(&fixes, &fix0, rest_end);
    let rest = (rest_end - t0 >= s.min_static_s && !steady).then_some(rest_end - t0);
    let level_span = if steady {
        rest_end - t0
    } else {
        rest.unwrap_or(1.0)
    };
    let (sum_dv, sum_dth, span) = imu
        .iter()
        .take_while(|i| i.t <= t0 + level_span + 1e-9)
        .fold((Vector3::zeros(), Vector3::zeros(), 0.0), |(v, w, t), i| {
            (
                v + i.inc.dv_ib_b.vector(),
                w + i.inc.dtheta_ib_b.vector(),
                t + i.inc.dt,
            )
        });
    let f = sum_dv / span;
    let w = sum_dth / span;
    let g = f.norm();
    if !(9.0..=10.6).contains(&g) {
        return Err(AlignError::NotGravity(g));
    }
    let roll = (-f.y).atan2(-f.z);
    let pitch = f.x.atan2(f.y.hypot(f.z));
    let level_sigma = match rest {
        Some(tr) => {
            (s.accel_bias_sigma_mps2.powi(2) + s.accel_vrw_mps_per_sqrt_s.powi(2) / tr).sqrt() / g
        }
        None => s.motion_level_sigma_rad,
    };
    // Body to level-frame (heading-free) rotation: C_hb = R_y(pitch) R_x(roll).
    let c_hb = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), pitch).into_inner()
        * nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), roll).into_inner();

    let mut gyro_sigma = None;
    if let Some(tr) = rest {
        let horiz = OMEGA_IE * lat.cos();
        let sw2 = s.gyro_bias_sigma_rad_s.powi(2) + s.gyro_arw_rad_per_sqrt_s.powi(2) / tr;
        let sigma = (sw2 / (horiz * horiz) + (lat.tan() * level_sigma).powi(2)).sqrt();
        if sigma <= s.max_gyrocompass_sigma_rad && horiz > 0.0 {
            let wh = c_hb * w;
            return Ok(Alignment {
                t: t0,
                roll,
                pitch,
                heading: (-wh.y).atan2(wh.x),
                level_sigma_rad: level_sigma,
                heading_sigma_rad: sigma,
                level: LevelSource::Rest { duration_s: tr },
                heading_source: HeadingSource::Gyrocompass { duration_s: tr },
                llh: [lat, lon, fix0.h],
                vel: [0.0; 3],
            });
        }
        gyro_sigma = Some(if sigma.is_finite() { sigma } else { f64::MAX });
    }

    // In-motion heading: from the first fix after the rest (the first fix without one).
    let start = match rest {
        Some(_) => fixes
            .iter()
            .position(|x| x.t >= rest_end - 1e-9)
            .unwrap_or(fixes.len() - 1),
        None => 0,
    };
    let a = fixes[start];
    // Long enough that the fixes' noise moves the course by about 4 deg at most.
    let need = |x: &Fix| s.motion_min_distance_m.max(20.0 * a.sigma.max(x.sigma));
    // Heading change from the start to t: the rate about the level frame's down axis. (In the
    // start's N frame, a tangent plane, so it holds at a pole too; the Earth rate is ignored.)
    // Asked for increasing times only, so the sum runs on from where it stopped.
    let down_b = c_hb.transpose() * Vector3::z();
    let (mut k_turn, mut turn) = (0, 0.0);
    let mut turned_at = |t: f64| -> f64 {
        while k_turn < imu.len() && imu[k_turn].t <= t {
            turn += imu[k_turn].inc.dtheta_ib_b.vector().dot(&down_b);
            k_turn += 1;
        }
        turn
    };
    // Each displacement between consecutive fixes points along the heading of its time (no
    // sideslip); turned back by the heading change since the start they all point along the
    // start heading, and their sum is its direction.
    let mut sum = Vector3::zeros();
    let mut path = vec![(fixes[start].t, sum)];
    let mut found = None;
    for k in start + 1..fixes.len() {
        let (p, q) = (&fixes[k - 1], &fixes[k]);
        let d = chord_m(&fix0, q) - chord_m(&fix0, p);
        let back =
            nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), -turned_at(0.5 * (p.t + q.t)));
        sum += back * Vector3::new(d.x, d.y, 0.0);
        path.push((q.t, sum));
        if sum.norm() >= need(q) {
            found = Some(q.t);
            break;
        }
    }
    let Some(t_end) = found else {
        let why = match gyro_sigma {
            Some(sg) => format!(
                "gyrocompassing over the rest gives {:.1} deg sigma and the track never moves {:.1} m",
                sg.to_degrees(),
                need(&a)
            ),
            None => format!(
                "no rest of {} s and the track never moves {:.1} m",
                s.min_static_s,
                need(&a)
            ),
        };
        return Err(AlignError::NoHeading(why));
    };
    // The direction of the turned-back path: its least-squares rate over all its points (not
    // just the end points, so the fixes' noise averages down).
    let (v, sigma_v) = ls_rate(&path, a.sigma);
    let heading0 = v.y.atan2(v.x);
    let turned = turned_at(t_end);
    let course_sigma = (sigma_v / v.xy().norm().max(1e-9)).atan();
    let vel = match rest {
        Some(_) => [0.0; 3],
        None => {
            // The displacement rate of the first fixes spanning at least a second.
            let k = fixes
                .iter()
                .position(|x| x.t >= fix0.t + 1.0)
                .unwrap_or(fixes.len() - 1);
            let dt = (fixes[k].t - fix0.t).max(1e-3);
            let v = chord_m(&fix0, &fixes[k]) / dt;
            [v.x, v.y, (fix0.h - fixes[k].h) / dt]
        }
    };
    Ok(Alignment {
        t: t0,
        roll,
        pitch,
        heading: crate::sim::sensors::wrap_pi(heading0),
        level_sigma_rad: level_sigma,
        heading_sigma_rad: s.motion_heading_sigma_rad.hypot(course_sigma),
        level: match rest {
            Some(tr) => LevelSource::Rest { duration_s: tr },
            None => LevelSource::SteadyMotion {
                duration_s: level_span,
            },
        },
        heading_source: HeadingSource::Motion {
            t_course: t_end,
            distance_m: sum.norm(),
            turned_rad: turned,
            gyrocompass_sigma_rad: gyro_sigma,
        },
        llh: [lat, lon, fix0.h],
        vel,
    })
}

/// Whether the fixes up to `until` show motion: the least-squares velocity of the fixes is
/// above 0.05 m/s and five times its own sigma.
fn moving(fixes: &[Fix], fix0: &Fix, until: f64) -> bool {
    let pts: Vec<(f64, Vector3<f64>)> = fixes
        .iter()
        .take_while(|x| x.t <= until)
        .map(|x| (x.t, chord_m(fix0, x)))
        .collect();
    if pts.len() < 3 {
        return false;
    }
    let (v, sigma_v) = ls_rate(&pts, fix0.sigma);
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

/// The displacement from `a` to `b` in `a`'s north, east, down [m].
fn chord_m(a: &Fix, b: &Fix) -> Vector3<f64> {
    delta_n(
        &Vec3::from_vector(a.n),
        a.h,
        &Vec3::from_vector(b.n),
        b.h,
        &Ellipsoid::WGS84,
    )
    .into_vector()
}

/// End time of the rest at the start (`t0` when there is none).
fn rest_length(imu: &[crate::dataset::records::ImuSample], t0: f64, s: &AlignSettings) -> f64 {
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
