//! Wild points with robust statistics: each measurement against a Theil-Sen line through its
//! neighbours, IMU spikes replaced by the local median rate.

use super::*;
use crate::stats::median;

pub(super) fn check_wild(w: &WildPoints, field: &str) -> Result<(), PreprocError> {
    if w.window < 5 || w.window.is_multiple_of(2) || w.window > 1001 {
        return Err(bad(
            format!("{field}.window"),
            "an odd neighbourhood size from 5 to 1001 expected",
        ));
    }
    if !(w.threshold.is_finite() && w.threshold >= 2.0) {
        return Err(bad(
            format!("{field}.threshold"),
            "a threshold of at least 2 robust sigmas expected",
        ));
    }
    Ok(())
}

/// The neighbours of `k` in a series of `n` (`window - 1` of them, `k` left out).
pub(super) fn neighbours(k: usize, n: usize, window: usize) -> Vec<usize> {
    let half = window / 2;
    let lo = k.saturating_sub(half).min(n.saturating_sub(window));
    let hi = (lo + window).min(n);
    (lo..hi).filter(|&j| j != k).collect()
}

/// Residual of `y[k]` from the Theil-Sen line through its neighbours, and their robust spread.
pub(super) fn line_residual(t: &[f64], y: &[f64], k: usize, nb: &[usize]) -> (f64, f64) {
    let mut slopes = Vec::with_capacity(nb.len() * nb.len() / 2);
    for (a, &i) in nb.iter().enumerate() {
        for &j in &nb[a + 1..] {
            if t[j] != t[i] {
                slopes.push((y[j] - y[i]) / (t[j] - t[i]));
            }
        }
    }
    let slope = if slopes.is_empty() {
        0.0
    } else {
        median(&mut slopes)
    };
    let mut icpt: Vec<f64> = nb.iter().map(|&j| y[j] - slope * (t[j] - t[k])).collect();
    let c = median(&mut icpt);
    let mut dev: Vec<f64> = nb
        .iter()
        .map(|&j| (y[j] - c - slope * (t[j] - t[k])).abs())
        .collect();
    (y[k] - c, 1.4826 * median(&mut dev))
}

/// Indices (in `records`) of sensor `i`'s wild points, with the reason.
pub(super) fn wild_measurements(
    records: &[Record],
    i: usize,
    w: &WildPoints,
) -> Vec<(usize, String)> {
    let idx: Vec<usize> = records
        .iter()
        .enumerate()
        .filter(|(_, r)| matches!(r, Record::Measurement(m) if m.sensor as usize == i))
        .map(|(k, _)| k)
        .collect();
    if idx.len() < w.window {
        return Vec::new();
    }
    let meas = |k: usize| match &records[idx[k]] {
        Record::Measurement(m) => *m,
        _ => unreachable!("indices of measurements"),
    };
    let t: Vec<f64> = (0..idx.len()).map(|k| meas(k).t).collect();
    // Components, each with its sigma: (name, values, sigmas).
    let first = meas(0).value;
    let mut comps: Vec<(&'static str, Vec<f64>, Vec<f64>)> = Vec::new();
    match first {
        MeasValue::Position { n_e, .. } => {
            let (mut no, mut ea, mut he, mut sh, mut sv) = (vec![], vec![], vec![], vec![], vec![]);
            for k in 0..idx.len() {
                if let MeasValue::Position {
                    n_e: n,
                    h,
                    sigma_horizontal_m,
                    sigma_height_m,
                } = meas(k).value
                {
                    let d = delta_n(
                        &Vec3::from_vector(n_e),
                        0.0,
                        &Vec3::from_vector(n),
                        0.0,
                        &Ellipsoid::WGS84,
                    );
                    no.push(d.get(0));
                    ea.push(d.get(1));
                    he.push(h);
                    sh.push(sigma_horizontal_m);
                    sv.push(sigma_height_m.unwrap_or(f64::INFINITY));
                }
            }
            comps.push(("north", no, sh.clone()));
            comps.push(("east", ea, sh));
            comps.push(("height", he, sv));
        }
        MeasValue::Dvl { .. } => {
            for (a, name) in ["x", "y", "z"].into_iter().enumerate() {
                let (v, s): (Vec<f64>, Vec<f64>) = (0..idx.len())
                    .map(|k| match meas(k).value {
                        MeasValue::Dvl { v_b, sigma_mps } => (v_b[a], sigma_mps),
                        _ => unreachable!("one kind per sensor"),
                    })
                    .unzip();
                comps.push((name, v, s));
            }
        }
        MeasValue::Heading { .. } => {
            // Unwrapped along the series, so that the line fit sees no jumps of 2 pi.
            let mut v = Vec::with_capacity(idx.len());
            let mut s = Vec::with_capacity(idx.len());
            for k in 0..idx.len() {
                if let MeasValue::Heading {
                    heading_rad,
                    sigma_rad,
                } = meas(k).value
                {
                    let x = match v.last() {
                        Some(&p) => p + wrap_pi(heading_rad - p),
                        None => heading_rad,
                    };
                    v.push(x);
                    s.push(sigma_rad);
                }
            }
            comps.push(("heading", v, s));
        }
        MeasValue::Velocity { .. } => {
            for (a, name) in ["north", "east", "down"].into_iter().enumerate() {
                let (v, s): (Vec<f64>, Vec<f64>) = (0..idx.len())
                    .map(|k| match meas(k).value {
                        MeasValue::Velocity {
                            v_n,
                            sigma_horizontal_mps,
                            sigma_vertical_mps,
                        } => (
                            v_n[a],
                            if a < 2 {
                                sigma_horizontal_mps
                            } else {
                                sigma_vertical_mps
                            },
                        ),
                        _ => unreachable!("one kind per sensor"),
                    })
                    .unzip();
                comps.push((name, v, s));
            }
        }
        MeasValue::Depth { .. }
        | MeasValue::Height { .. }
        | MeasValue::Range { .. }
        | MeasValue::Odometer { .. } => {
            let (v, s): (Vec<f64>, Vec<f64>) = (0..idx.len())
                .map(|k| match meas(k).value {
                    MeasValue::Depth { depth_m, sigma_m } => (depth_m, sigma_m),
                    MeasValue::Height { h_m, sigma_m } => (h_m, sigma_m),
                    MeasValue::Range { range_m, sigma_m } => (range_m, sigma_m),
                    MeasValue::Odometer {
                        speed_mps,
                        sigma_mps,
                    } => (speed_mps, sigma_mps),
                    _ => unreachable!("one kind per sensor"),
                })
                .unzip();
            comps.push(("value", v, s));
        }
        // Constraints: nothing to compare with a neighbour.
        MeasValue::Zupt { .. } | MeasValue::Nhc { .. } | MeasValue::Zaru { .. } => {
            return Vec::new();
        }
    }
    let mut out = Vec::new();
    for k in 0..idx.len() {
        let nb = neighbours(k, idx.len(), w.window);
        for (name, y, sig) in &comps {
            if !sig[k].is_finite() {
                continue;
            }
            let (r, spread) = line_residual(&t, y, k, &nb);
            let bound = w.threshold * spread.max(sig[k]);
            if r.abs() > bound {
                out.push((
                    idx[k],
                    format!("{name} residual {r:.4} beyond {bound:.4} (robust spread {spread:.4}, sigma {})", sig[k]),
                ));
                break;
            }
        }
    }
    out
}

/// Replace IMU spikes (per axis of rate and specific force) by the local median.
pub(super) fn imu_spikes(
    records: &mut [Record],
    w: &WildPoints,
    changes: &mut Vec<Change>,
) -> usize {
    let idx: Vec<usize> = records
        .iter()
        .enumerate()
        .filter(|(_, r)| matches!(r, Record::Imu(_)))
        .map(|(k, _)| k)
        .collect();
    if idx.len() < w.window {
        return 0;
    }
    let sample = |records: &[Record], k: usize| match &records[idx[k]] {
        Record::Imu(s) => *s,
        _ => unreachable!("indices of IMU samples"),
    };
    let samples: Vec<ImuSample> = (0..idx.len()).map(|k| sample(records, k)).collect();
    let rate = |s: &ImuSample, c: usize| {
        if c < 3 {
            s.inc.dtheta_ib_b.get(c) / s.inc.dt
        } else {
            s.inc.dv_ib_b.get(c - 3) / s.inc.dt
        }
    };
    let mut n = 0;
    for k in 0..idx.len() {
        let nb = neighbours(k, idx.len(), w.window);
        let mut fixed = samples[k];
        let mut why = Vec::new();
        for c in 0..6 {
            let mut v: Vec<f64> = nb.iter().map(|&j| rate(&samples[j], c)).collect();
            let med = median(&mut v);
            let mut dev: Vec<f64> = nb
                .iter()
                .map(|&j| (rate(&samples[j], c) - med).abs())
                .collect();
            // A floor so that quantised, nearly constant data do not turn noise into spikes.
            let spread = (1.4826 * median(&mut dev)).max(1e-9 + 1e-6 * med.abs());
            let x = rate(&samples[k], c);
            if (x - med).abs() > w.threshold * spread {
                let dt = fixed.inc.dt;
                if c < 3 {
                    let mut d = fixed.inc.dtheta_ib_b.into_vector();
                    d[c] = med * dt;
                    fixed.inc.dtheta_ib_b = Vec3::from_vector(d);
                } else {
                    let mut d = fixed.inc.dv_ib_b.into_vector();
                    d[c - 3] = med * dt;
                    fixed.inc.dv_ib_b = Vec3::from_vector(d);
                }
                let axis = [
                    "gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z",
                ][c];
                why.push(format!(
                    "{axis} {x:.6} vs median {med:.6} (spread {spread:.3e})"
                ));
            }
        }
        if !why.is_empty() {
            records[idx[k]] = Record::Imu(fixed);
            changes.push(Change {
                t: fixed.t,
                stream: "imu".into(),
                step: "wild points",
                action: "replaced",
                why: why.join("; "),
            });
            n += 1;
        }
    }
    n
}
