//! What every importer shares: the IMU's axes (named or as a mapping) and the check that the
//! data agree with them, the fixes inside the IMU's time span, and the land-vehicle
//! constraint's pseudo-measurements.

use nalgebra::{Matrix3, Vector3};

use crate::dataset::records::{MeasValue, Measurement, Record};

/// The rotation from a file's sensor axes to forward-right-down, from a name or a mapping.
///
/// Names: `frd` (x forward, y right, z down), `flu` (x forward, y left, z up), `rfu` (x right,
/// y forward, z up). A mapping gives the body's forward, right and down axes as signed file
/// axes, comma separated: `x,-y,-z` is `flu`, `y,x,-z` is `rfu`. The mapping must be a
/// rotation: a mirror image (a left-handed set, such as `x,y,-z`) is refused, since no
/// mounting turns a right-handed IMU into it.
pub fn parse_axes(s: &str) -> Result<Matrix3<f64>, String> {
    let mapping = match s.trim() {
        "frd" => "x,y,z",
        "flu" => "x,-y,-z",
        "rfu" => "y,x,-z",
        m => m,
    };
    let parts: Vec<&str> = mapping.split(',').map(str::trim).collect();
    let usage =
        "frd, flu, rfu, or the body's forward,right,down axes as signed file axes such as x,-y,-z";
    if parts.len() != 3 {
        return Err(format!(
            "axes `{}`: expected {usage}",
            crate::policy::clip(s)
        ));
    }
    let mut r: Matrix3<f64> = Matrix3::zeros();
    for (row, p) in parts.iter().enumerate() {
        let (sign, axis) = match p.strip_prefix('-') {
            Some(a) => (-1.0, a),
            None => (1.0, p.strip_prefix('+').unwrap_or(p)),
        };
        let col = match axis {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => {
                return Err(format!(
                    "axes `{}`: `{}` is not a signed axis (x, -x, y, ...); expected {usage}",
                    crate::policy::clip(s),
                    crate::policy::clip(p)
                ));
            }
        };
        r[(row, col)] = sign;
    }
    let det = r.determinant();
    if (det - 1.0).abs() > 1e-9 {
        return Err(format!(
            "axes `{}`: {}",
            crate::policy::clip(s),
            if det.abs() < 0.5 {
                "a file axis is used twice".to_owned()
            } else {
                "a mirror image (left-handed), not a rotation of the sensor".to_owned()
            }
        ));
    }
    Ok(r)
}

/// What the accelerometers say of the stated axes at the start of the data.
#[derive(Clone, Debug, PartialEq)]
pub struct LevelCheck {
    /// Median specific force over the first second (per axis, of the valid samples), body
    /// forward-right-down [m/s^2].
    pub f_b: Vector3<f64>,
    /// Roll and pitch that specific force implies [rad].
    pub roll: f64,
    /// Pitch [rad].
    pub pitch: f64,
    /// A warning (an unusual but possible start), if any.
    pub warning: Option<String>,
}

/// Largest tilt of the vehicle at the start accepted without an error [deg]: a land vehicle,
/// a ship or an AUV starts within a few tens of degrees of level; 60 deg or more is a wrong
/// axis option (an upside-down or sideways IMU), not a vehicle.
pub const MAX_START_TILT_DEG: f64 = 60.0;

/// Range of the median specific force over the first second accepted at import [g]: outside it
/// the accelerometer unit or the file's layout is wrong (see [`check_level`]).
pub const MIN_START_G: f64 = 0.2;
/// See [`MIN_START_G`].
pub const MAX_START_G: f64 = 5.0;

/// Check at import that the accelerometers over the first second (in body axes, after the axis
/// option) agree with a vehicle near level: the specific force points up, about 1 g. An error
/// (naming `what`, the file, what was found and the likely option) when the implied tilt is
/// [`MAX_START_TILT_DEG`] or more, for instance a z-up IMU imported as forward-right-down, or
/// when the magnitude is outside [`MIN_START_G`] .. [`MAX_START_G`] (a unit or layout
/// mistake, with the likely one named); a warning when it is beyond 0.5 g .. 1.5 g or the
/// tilt is above 30 deg. `option` names
/// the axis option and its value (`--axes frd`), for the hint.
pub fn check_level(
    recs: &[Record],
    what: &str,
    option: (&str, &str),
) -> Result<LevelCheck, super::navego::ImportError> {
    // Per-sample specific force over the first second, without the samples the estimator
    // refuses (NaN, above 1000 g, ...: it bridges them).
    let mut per: [Vec<f64>; 3] = Default::default();
    let (mut dt, mut t0, mut samples) = (0.0, None, 0usize);
    for r in recs {
        if let Record::Imu(s) = r {
            // Samples the estimator refuses, and dead ones (every increment exactly zero, as
            // a sensor warming up writes them: 0.6 s of them decided the median), are not
            // the accelerometers' reading; the second starts at the first live sample.
            let dead = *s.inc.dv_ib_b.vector() == Vector3::zeros()
                && *s.inc.dtheta_ib_b.vector() == Vector3::zeros();
            if dead || crate::strapdown::validate(&s.inc).is_err() {
                continue;
            }
            let t0 = *t0.get_or_insert(s.t - s.inc.dt);
            if s.t - t0 > 1.0 && dt > 0.0 {
                break;
            }
            let f = s.inc.dv_ib_b.vector() / s.inc.dt;
            for k in 0..3 {
                per[k].push(f[k]);
            }
            dt += s.inc.dt;
            samples += 1;
        }
    }
    let [mut fx, mut fy, mut fz] = per;
    let err = |w: String| super::navego::ImportError {
        file: what.into(),
        what: w,
    };
    if dt <= 0.0 {
        return Err(err(
            "no IMU samples with data (none, or every increment exactly zero or refused)".into(),
        ));
    }
    // Each axis's median (dt > 0: a sample in each): a few spikes in the first second do not
    // decide the file (a 900 g knock moved the rover's 200 Hz mean to 5.5 g); at rest it is
    // the mean to the noise.
    use crate::stats::median;
    let f = Vector3::new(median(&mut fx), median(&mut fy), median(&mut fz));
    let g = 9.81;
    let tilt = (-f.z / f.norm()).clamp(-1.0, 1.0).acos().to_degrees();
    let (roll, pitch) = crate::align::level_from_specific_force(&f);
    let found = format!(
        "over the first second the accelerometers read a median of ({:.2}, {:.2}, {:.2}) m/s^2 in body forward-right-down axes",
        f.x, f.y, f.z
    );
    if !f.norm().is_finite() || f.norm() < 1e-6 {
        return Err(err(format!(
            "{found}: no gravity at all (free fall, or no accelerometer data?)"
        )));
    }
    if tilt >= MAX_START_TILT_DEG {
        let (flag, given) = option;
        let hint = if f.z > 0.5 * g {
            let other = match given {
                "frd" => format!("try `{flag} flu`"),
                "flu" => format!("try `{flag} frd`"),
                _ => "negate its down axis and one horizontal axis".to_owned(),
            };
            format!(
                "+1 g on the down axis: the vehicle would be upside down; the IMU's z axis points the other way than `{flag} {given}` says ({other})"
            )
        } else {
            format!(
                "gravity along a horizontal axis: the vehicle would be on its side or nose; `{flag} {given}` is likely wrong"
            )
        };
        return Err(err(format!(
            "{found}, a tilt of {tilt:.0} deg (roll {:.0} deg, pitch {:.0} deg) for the stated axes; {hint}",
            roll.to_degrees(),
            pitch.to_degrees()
        )));
    }
    // A median specific force outside 0.2 g .. 5 g over the first second is no vehicle's: a unit
    // or a layout is wrong (g for m/s^2; rates where increments belong), and the estimator
    // would leave the Earth within seconds (a height of -2e5 m at 125 s).
    if !(MIN_START_G * g..=MAX_START_G * g).contains(&f.norm()) {
        let n = f.norm();
        let mean_dt = dt / samples.max(1) as f64;
        let hint = if (0.5..=2.0).contains(&n) {
            "about 1 in these units: the accelerometers are likely in g, not m/s^2".to_owned()
        } else if (0.5 * g..=1.5 * g).contains(&(n * mean_dt)) {
            format!(
                "1 g divided by the sample interval ({mean_dt:.4} s): the values are likely accelerations where velocity increments belong"
            )
        } else if (0.5 * g..=1.5 * g).contains(&(n / mean_dt)) {
            format!(
                "1 g times the sample interval ({mean_dt:.4} s): the values are likely velocity increments where accelerations belong"
            )
        } else {
            "the accelerometer unit or layout is wrong".to_owned()
        };
        return Err(err(format!(
            "{found}, |f| = {n:.3} m/s^2, outside {MIN_START_G} g .. {MAX_START_G} g for any vehicle at its start; {hint}"
        )));
    }
    let warning = if !(0.5 * g..=1.5 * g).contains(&f.norm()) {
        Some(format!(
            "{found}, |f| = {:.2} m/s^2, far from 1 g: not at rest, or not m/s^2",
            f.norm()
        ))
    } else if tilt > 30.0 {
        Some(format!(
            "{found}, a tilt of {tilt:.0} deg: an unusual start; check the axes"
        ))
    } else {
        None
    };
    Ok(LevelCheck {
        f_b: f,
        roll,
        pitch,
        warning,
    })
}

/// The time span of the IMU samples and how many measurements fall outside it.
pub fn outside_imu_span(recs: &[Record]) -> ((f64, f64), usize, usize) {
    let mut span = (f64::INFINITY, f64::NEG_INFINITY);
    for r in recs {
        if let Record::Imu(s) = r {
            span.0 = span.0.min(s.t - s.inc.dt);
            span.1 = span.1.max(s.t);
        }
    }
    let (mut inside, mut outside) = (0, 0);
    for r in recs {
        if let Record::Measurement(m) = r {
            if m.t < span.0 || m.t > span.1 {
                outside += 1;
            } else {
                inside += 1;
            }
        }
    }
    (span, inside, outside)
}

/// How a GNSS velocity agrees with the track of its own fixes: over stretches of the track,
/// the velocity's integral against the position change. A velocity read in the wrong frame
/// (ENU taken as NED swaps north and east and turns the vertical), in the wrong unit (km/h,
/// cm/s) or from the wrong columns misses it by a large part of it; a right one only by the
/// fixes' noise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VelocityTrack {
    /// Stretches compared: each runs from a fix until the track or the velocity's integral
    /// has moved [`VELOCITY_CHECK_MIN_M`] and 10 sigmas of the position change (from the
    /// two fixes' stated sigmas, horizontal and height), over fixes
    /// that all have a velocity, no two more than [`VELOCITY_CHECK_MAX_GAP_S`] apart, for at
    /// most [`VELOCITY_CHECK_MAX_S`].
    pub stretches: usize,
    /// Median over the stretches of `|dr - int v| / max(|dr|, |int v|)`.
    pub median_miss: f64,
    /// Median over the stretches of `|int v| / |dr|` (a unit mistake shows as its factor).
    pub median_ratio: f64,
    /// The median miss of the same velocities read in the other frame (NED as ENU: north and
    /// east swapped, the vertical negated), over the same stretches.
    pub other_frame_miss: f64,
}

/// The least displacement of a compared stretch [m].
pub const VELOCITY_CHECK_MIN_M: f64 = 10.0;
/// The longest stretch compared [s].
pub const VELOCITY_CHECK_MAX_S: f64 = 600.0;
/// The longest interval between two fixes inside a stretch [s].
pub const VELOCITY_CHECK_MAX_GAP_S: f64 = 2.5;
/// A median miss above this refuses the velocity: it misses half the track's motion.
pub const VELOCITY_MISS_REFUSED: f64 = 0.5;
/// A median miss above this is warned of.
pub const VELOCITY_MISS_WARNED: f64 = 0.2;
/// A median length ratio outside `1 / this .. this` refuses the velocity (a unit factor `k`
/// misses by only `(k - 1) / k`: knots by 0.49).
pub const VELOCITY_RATIO_REFUSED: f64 = 1.5;
/// The fewest stretches on which the check refuses (fewer only warn).
pub const VELOCITY_REFUSE_STRETCHES: usize = 5;

/// What the check against the track concludes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VelocityVerdict {
    /// The velocity fits the track, and in the other frame it does not.
    Agrees,
    /// It fits, and fits read in the other frame too (a track along the north-east diagonal
    /// cannot tell them): warned of.
    EitherFrame,
    /// It misses the track by more than [`VELOCITY_MISS_WARNED`] or its length is off:
    /// refused when `refuse` (past [`VELOCITY_MISS_REFUSED`] or [`VELOCITY_RATIO_REFUSED`] on
    /// at least [`VELOCITY_REFUSE_STRETCHES`] stretches), else warned of.
    Disagrees {
        /// Whether the import is refused.
        refuse: bool,
    },
}

impl VelocityTrack {
    /// The verdict on the velocity (see [`VelocityVerdict`]).
    pub fn verdict(&self) -> VelocityVerdict {
        let r = VELOCITY_RATIO_REFUSED;
        let ratio_off = !(1.0 / r..=r).contains(&self.median_ratio);
        if self.median_miss <= VELOCITY_MISS_WARNED && !ratio_off {
            if self.other_frame_miss <= VELOCITY_MISS_WARNED {
                VelocityVerdict::EitherFrame
            } else {
                VelocityVerdict::Agrees
            }
        } else {
            VelocityVerdict::Disagrees {
                refuse: (self.median_miss > VELOCITY_MISS_REFUSED || ratio_off)
                    && self.stretches >= VELOCITY_REFUSE_STRETCHES,
            }
        }
    }

    /// The unit mistake the length ratio suggests, if it is within 10 % of a usual one.
    pub fn unit_hint(&self) -> Option<&'static str> {
        [(3.6, "km/h"), (1.944, "knots")]
            .into_iter()
            .find(|(k, _)| (self.median_ratio / k - 1.0).abs() < 0.1)
            .map(|(_, unit)| unit)
    }
}

/// Compare sensor `velocity`'s measurements with the fixes of sensor `position` at the same
/// epochs (the importers put a fix's velocity at its time), integrated by the trapezoid rule
/// in Earth-fixed axes. `None` when fewer than three stretches move far enough to tell (a
/// track standing still, or too short). A fix within 10 km of a pole, where north is not
/// defined well enough, ends a stretch.
pub fn velocity_against_track(
    recs: &[Record],
    position: u16,
    velocity: u16,
) -> Option<VelocityTrack> {
    use crate::earth::Ellipsoid;
    use crate::frames::Vec3;
    use crate::nvector::{c_en_from_n, n_and_h_to_ecef, pole_distance_m};
    struct Fix {
        t: f64,
        r_e: Vector3<f64>,
        sigma: f64,
        c_en: Matrix3<f64>,
        usable: bool,
    }
    let mut fixes: Vec<Fix> = Vec::new();
    let mut vels: Vec<(f64, Vector3<f64>)> = Vec::new();
    for r in recs {
        let Record::Measurement(m) = r else { continue };
        match &m.value {
            MeasValue::Position {
                n_e,
                h,
                sigma_horizontal_m,
                sigma_height_m,
            } if m.sensor == position => {
                let n = Vec3::from_vector(*n_e);
                fixes.push(Fix {
                    t: m.t,
                    r_e: n_and_h_to_ecef(&n, *h, &Ellipsoid::WGS84).into_vector(),
                    // The sigma of the fix's 3-D error's norm.
                    sigma: (2.0 * sigma_horizontal_m.powi(2)
                        + sigma_height_m.unwrap_or(*sigma_horizontal_m).powi(2))
                    .sqrt(),
                    c_en: *c_en_from_n(&n).matrix(),
                    usable: pole_distance_m(&n) >= crate::filter::models::NEAR_POLE_M,
                });
            }
            MeasValue::Velocity { v_n, .. } if m.sensor == velocity => vels.push((m.t, *v_n)),
            _ => {}
        }
    }
    fixes.sort_by(|a, b| a.t.total_cmp(&b.t));
    vels.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Each fix's velocity in E, as given and in the other frame.
    let swap = Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0);
    let mut v = vels.iter().peekable();
    let with_v: Vec<Option<(Vector3<f64>, Vector3<f64>)>> = fixes
        .iter()
        .map(|f| {
            while v.peek().is_some_and(|(t, _)| *t < f.t) {
                v.next();
            }
            match v.peek() {
                Some((t, x)) if *t == f.t && f.usable && x.iter().all(|c| c.is_finite()) => {
                    Some((f.c_en * x, f.c_en * swap * x))
                }
                _ => None,
            }
        })
        .collect();
    let (mut miss, mut ratio, mut other) = (Vec::new(), Vec::new(), Vec::new());
    let mut i = 0;
    while i + 1 < fixes.len() {
        let Some(_) = with_v[i] else {
            i += 1;
            continue;
        };
        // Ten sigmas of the position change's error (two fixes' errors).
        let need_at = |k: usize| 10.0 * std::f64::consts::SQRT_2 * fixes[k].sigma;
        let need = VELOCITY_CHECK_MIN_M.max(need_at(i));
        let (mut int, mut int_other) = (Vector3::zeros(), Vector3::zeros());
        let mut j = i;
        let mut done = false;
        while j + 1 < fixes.len() {
            let (a, b) = (&fixes[j], &fixes[j + 1]);
            let (Some((va, oa)), Some((vb, ob))) = (with_v[j], with_v[j + 1]) else {
                break;
            };
            let dt = b.t - a.t;
            if !(dt > 0.0 && dt <= VELOCITY_CHECK_MAX_GAP_S)
                || b.t - fixes[i].t > VELOCITY_CHECK_MAX_S
            {
                break;
            }
            int += 0.5 * dt * (va + vb);
            int_other += 0.5 * dt * (oa + ob);
            j += 1;
            let need = need.max(need_at(j));
            let dr = fixes[j].r_e - fixes[i].r_e;
            if dr.norm().max(int.norm()) >= need {
                let d = dr.norm();
                miss.push((dr - int).norm() / d.max(int.norm()));
                other.push((dr - int_other).norm() / d.max(int_other.norm()));
                ratio.push(int.norm() / d);
                done = true;
                break;
            }
        }
        // The next stretch starts where this one ended (or at the fix that broke it).
        i = if done { j } else { j.max(i + 1) };
    }
    if miss.len() < 3 {
        return None;
    }
    use crate::stats::median;
    Some(VelocityTrack {
        stretches: miss.len(),
        median_miss: median(&mut miss),
        median_ratio: median(&mut ratio),
        other_frame_miss: median(&mut other),
    })
}

/// Insert the non-holonomic constraint's pseudo-measurements (zero lateral and vertical
/// velocity of the sensor's body point, 1 sigma `sigma_mps`) for sensor `sensor` at `rate_hz`,
/// on the IMU epochs, in time order. Returns the count.
pub fn add_nhc(recs: &mut Vec<Record>, sensor: u16, rate_hz: f64, sigma_mps: f64) -> usize {
    let step = 1.0 / rate_hz;
    let mut out = Vec::with_capacity(recs.len() + recs.len() / 10);
    let mut next = f64::NEG_INFINITY;
    let mut n = 0;
    for r in recs.drain(..) {
        let t = match &r {
            Record::Imu(s) => Some(s.t),
            _ => None,
        };
        out.push(r);
        if let Some(t) = t
            && t + 1e-9 >= next
        {
            next = if next.is_finite() && t < next + step {
                next + step
            } else {
                t + step
            };
            out.push(Record::Measurement(Measurement {
                sensor,
                t,
                value: MeasValue::Nhc {
                    lateral_mps: 0.0,
                    vertical_mps: 0.0,
                    sigma_mps,
                },
            }));
            n += 1;
        }
    }
    *recs = out;
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn named_axes_equal_their_mappings_and_mirrors_are_refused() {
        let flu = parse_axes("flu").unwrap();
        assert_eq!(flu, parse_axes("x,-y,-z").unwrap());
        // A z-up sensor's +z reading (gravity reaction up) is -z in forward-right-down.
        assert_eq!(
            flu * Vector3::new(0.0, 0.0, 9.8),
            Vector3::new(0.0, 0.0, -9.8)
        );
        // rfu: the file's y is forward.
        assert_eq!(
            parse_axes("rfu").unwrap() * Vector3::new(0.0, 1.0, 0.0),
            Vector3::new(1.0, 0.0, 0.0)
        );
        assert_eq!(parse_axes("frd").unwrap(), Matrix3::identity());
        assert!(parse_axes("x,y,-z").unwrap_err().contains("mirror"));
        assert!(parse_axes("x,x,z").unwrap_err().contains("twice"));
        assert!(parse_axes("fru").unwrap_err().contains("expected"));
        assert!(parse_axes("x,w,z").unwrap_err().contains("`w`"));
    }

    /// A car driving a 200 m circle at 10 m/s while climbing 0.5 m/s, 1 Hz fixes with 2 m
    /// horizontal and 3 m height noise around `(lat, lon)` [deg], and its NED velocity with
    /// 0.05 m/s noise, turned by `as_given` before it is written (the file's mistake).
    fn circle(lat: f64, lon: f64, as_given: impl Fn(Vector3<f64>) -> Vector3<f64>) -> Vec<Record> {
        track(lat, lon, 200.0, 0.0, as_given)
    }

    /// The same on a circle of `radius` [m], starting at course `course` [rad].
    fn track(
        lat: f64,
        lon: f64,
        radius: f64,
        course: f64,
        as_given: impl Fn(Vector3<f64>) -> Vector3<f64>,
    ) -> Vec<Record> {
        use crate::earth::Ellipsoid;
        use crate::frames::Vec3;
        use crate::nvector::{c_en_from_n, ecef_to_n_and_h, n_and_h_to_ecef};
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut g = move || -> f64 { StandardNormal.sample(&mut rng) };
        let n0 = crate::nvector::n_from_lat_lon(lat.to_radians(), lon.to_radians());
        let c0 = *c_en_from_n(&n0).matrix();
        let r0 = n_and_h_to_ecef(&n0, 100.0, &Ellipsoid::WGS84).into_vector();
        let speed = 10.0;
        let turn = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), course);
        let mut out = Vec::new();
        for k in 0..300 {
            let t = f64::from(k);
            let a = speed * t / radius;
            let p_n = turn * Vector3::new(radius * a.sin(), radius * (1.0 - a.cos()), -0.5 * t);
            let v_n0 = turn * Vector3::new(speed * a.cos(), speed * a.sin(), -0.5);
            let r_e = r0 + c0 * p_n;
            let pos = ecef_to_n_and_h(&Vec3::from_vector(r_e), &Ellipsoid::WGS84).unwrap();
            let c = *c_en_from_n(&pos.n_eb_e).matrix();
            // The velocity in the fix's own north-east-down axes.
            let v_n = c.transpose() * c0 * v_n0 + Vector3::new(g(), g(), g()) * 0.05;
            let noisy = r_e + c * Vector3::new(2.0 * g(), 2.0 * g(), 3.0 * g());
            let fix = ecef_to_n_and_h(&Vec3::from_vector(noisy), &Ellipsoid::WGS84).unwrap();
            out.push(Record::Measurement(Measurement {
                sensor: 0,
                t,
                value: MeasValue::Position {
                    n_e: fix.n_eb_e.into_vector(),
                    h: fix.h,
                    sigma_horizontal_m: 2.0,
                    sigma_height_m: Some(3.0),
                },
            }));
            out.push(Record::Measurement(Measurement {
                sensor: 1,
                t,
                value: MeasValue::Velocity {
                    v_n: as_given(v_n),
                    sigma_horizontal_mps: 0.05,
                    sigma_vertical_mps: 0.05,
                },
            }));
        }
        out
    }

    #[test]
    fn a_velocity_in_the_wrong_frame_or_unit_misses_its_track() {
        let enu = |v: Vector3<f64>| Vector3::new(v.y, v.x, -v.z);
        // Anywhere: mid-latitude, across the date line, and 20 km from the North Pole.
        for (lat, lon) in [(59.91, 10.75), (-33.0, 179.999), (89.82, -179.999)] {
            let right = velocity_against_track(&circle(lat, lon, |v| v), 0, 1).unwrap();
            assert!(right.stretches >= 10, "{right:?}");
            assert!(right.median_miss < 0.1, "{lat} {lon}: {right:?}");
            assert!((right.median_ratio - 1.0).abs() < 0.1, "{right:?}");
            assert!(right.other_frame_miss > VELOCITY_MISS_REFUSED, "{right:?}");
            // East-north-up written where north-east-down is read.
            let swapped = velocity_against_track(&circle(lat, lon, enu), 0, 1).unwrap();
            assert!(swapped.median_miss > VELOCITY_MISS_REFUSED, "{swapped:?}");
            assert!(swapped.other_frame_miss < 0.1, "{swapped:?}");
            // km/h.
            let kmh = velocity_against_track(&circle(lat, lon, |v| v * 3.6), 0, 1).unwrap();
            assert!(kmh.median_miss > VELOCITY_MISS_REFUSED, "{kmh:?}");
            assert!((kmh.median_ratio - 3.6).abs() < 0.2, "{kmh:?}");
            // Only the vertical's sign wrong (a climb read as a descent): 0.5 of 10 m/s is too
            // little to be seen against the fixes' noise, and passes.
            let up =
                velocity_against_track(&circle(lat, lon, |v| Vector3::new(v.x, v.y, -v.z)), 0, 1)
                    .unwrap();
            assert!(up.median_miss < VELOCITY_MISS_WARNED, "{up:?}");
            println!(
                "{lat} {lon}: right {right:?}\n  enu {swapped:?}\n  km/h {kmh:?}\n  up {up:?}"
            );
        }
        // A straight drive along the north-east diagonal cannot tell the frames apart: both
        // fit, and the importer warns of it (3 km of a 1000 km circle at a course of 45 deg).
        let ne = track(59.91, 10.75, 1e6, std::f64::consts::FRAC_PI_4, |v| v);
        let both = velocity_against_track(&ne, 0, 1).unwrap();
        println!("north-east diagonal: {both:?}");
        assert!(both.median_miss < 0.1, "{both:?}");
        assert!(both.other_frame_miss < VELOCITY_MISS_WARNED, "{both:?}");
        // Within 10 km of the pole nothing is compared.
        assert_eq!(
            velocity_against_track(&circle(89.95, 0.0, |v| v), 0, 1),
            None
        );
        // A velocity at no fix's epoch, or another sensor's, is not compared.
        let mut shifted = circle(59.91, 10.75, |v| v);
        for r in &mut shifted {
            if let Record::Measurement(m) = r
                && m.sensor == 1
            {
                m.t += 0.5;
            }
        }
        assert_eq!(velocity_against_track(&shifted, 0, 1), None);
        assert_eq!(
            velocity_against_track(&circle(59.91, 10.75, |v| v), 0, 2),
            None
        );
    }

    #[test]
    fn the_verdict_refuses_a_wrong_frame_or_unit_only_on_enough_stretches() {
        use VelocityVerdict::*;
        let track = |median_miss, median_ratio, other_frame_miss, stretches| VelocityTrack {
            stretches,
            median_miss,
            median_ratio,
            other_frame_miss,
        };
        let v = |miss, ratio, other, stretches| track(miss, ratio, other, stretches).verdict();
        assert_eq!(v(0.05, 1.0, 1.3, 9), Agrees);
        assert_eq!(v(0.05, 1.0, 0.1, 9), EitherFrame);
        assert_eq!(v(1.3, 1.0, 0.05, 9), Disagrees { refuse: true });
        assert_eq!(v(1.3, 1.0, 0.05, 4), Disagrees { refuse: false });
        // Knots: under the miss line, refused by the ratio.
        assert_eq!(v(0.49, 1.944, 0.9, 23), Disagrees { refuse: true });
        assert_eq!(v(0.3, 1.0, 0.9, 23), Disagrees { refuse: false });
        assert_eq!(track(0.49, 1.944, 0.9, 23).unit_hint(), Some("knots"));
        assert_eq!(track(0.72, 3.582, 0.9, 44).unit_hint(), Some("km/h"));
        assert_eq!(track(0.3, 1.0, 0.9, 9).unit_hint(), None);
    }
}
