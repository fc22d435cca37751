//! Trajectory export: reading aidnav's own `filter.csv`/`smoothed.csv`, and writing Applanix
//! SBET + SMRMSG (the binary trajectory and accuracy files that survey and mapping software
//! read), KML and GeoJSON tracks, and plain CSV.
//!
//! SBET (`sbet_*.out`): one record of 17 little-endian f64 per epoch, 136 bytes, no header:
//! time [s, GPS seconds of week: mission time plus the given offset], latitude [rad],
//! longitude [rad], height above the WGS-84 ellipsoid [m], velocity x, y, z [m/s] in the
//! wander-azimuth frame (x at the wander angle from north towards east, y 90 degrees right of
//! it, z down; aidnav writes a wander angle of 0, so x, y, z are north, east, down), roll,
//! pitch, heading [rad], wander angle [rad], body acceleration x, y, z
//! [m/s^2] and body angular rate x, y, z [rad/s] (forward-right-down; both differenced from
//! the exported trajectory: the acceleration is the NED velocity's rate in body axes, the rate
//! is the body's rotation relative to the Earth; they describe the trajectory, not raw IMU
//! data).
//!
//! SMRMSG (`smrmsg_*.out`): one record of 10 little-endian f64 per epoch, 80 bytes: time [s],
//! north, east, down position RMS [m], north, east, down velocity RMS [m/s], roll, pitch,
//! heading RMS [arc minutes]. aidnav writes the 1-sigma of its (smoothed) covariance.

use std::io::{self, BufRead, Write};

use crate::frames::Vec3;
use crate::nvector::{Position, n_from_lat_lon};
use crate::rotation::{Euler, log_so3};
use crate::strapdown::NavState;

/// One epoch of an exported trajectory, in output units converted to SI.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajectoryRow {
    /// Time [s].
    pub t: f64,
    /// Latitude [rad].
    pub lat: f64,
    /// Longitude [rad].
    pub lon: f64,
    /// Height [m].
    pub h: f64,
    /// Velocity north, east, down [m/s].
    pub v_ned: [f64; 3],
    /// Roll, pitch, heading [rad].
    pub rph: [f64; 3],
    /// Position sigma north, east, down [m] (NaN if absent).
    pub sigma_ned: [f64; 3],
    /// Velocity sigma north, east, down [m/s].
    pub sigma_v_ned: [f64; 3],
    /// Roll, pitch, heading sigma [rad].
    pub sigma_rph: [f64; 3],
}

/// A CSV reading error, located.
#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    /// I/O.
    #[error("{file}: {source}")]
    Io {
        /// File.
        file: String,
        /// Cause.
        #[source]
        source: io::Error,
    },
    /// A problem at a line.
    #[error("{file}:{line}: {message}")]
    Line {
        /// File.
        file: String,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        message: String,
    },
}

const NAV_COLUMNS: [&str; 10] = [
    "t",
    "lat_deg",
    "lon_deg",
    "h",
    "v_n",
    "v_e",
    "v_d",
    "roll_deg",
    "pitch_deg",
    "heading_deg",
];
const SIGMA_COLUMNS: [&str; 9] = [
    "sigma_n",
    "sigma_e",
    "sigma_d",
    "sigma_v_n",
    "sigma_v_e",
    "sigma_v_d",
    "sigma_roll_deg",
    "sigma_pitch_deg",
    "sigma_heading_deg",
];

/// Read a trajectory CSV with the `DESIGN.md` columns (`filter.csv`, `smoothed.csv`, or
/// `truth.csv` without sigmas). Times must increase; every value must be finite and in its
/// unit's range (latitude within 90 deg, height within the supported range, sigmas >= 0),
/// except an attitude unknown as a whole (NaN roll, pitch and heading, as an imported
/// reference track has). An error names the file, line and column.
pub fn read_trajectory_csv<R: BufRead>(r: R, file: &str) -> Result<Vec<TrajectoryRow>, CsvError> {
    let mut lines = r.lines();
    let io_err = |source| CsvError::Io {
        file: file.to_owned(),
        source,
    };
    let header = lines
        .next()
        .ok_or_else(|| CsvError::Line {
            file: file.into(),
            line: 1,
            message: "empty file".into(),
        })?
        .map_err(io_err)?;
    let cols: Vec<&str> = header.split(',').collect();
    let find = |name: &str| cols.iter().position(|c| c.trim() == name);
    let nav: Vec<usize> = NAV_COLUMNS
        .iter()
        .map(|c| {
            find(c).ok_or_else(|| CsvError::Line {
                file: file.into(),
                line: 1,
                message: format!("no column `{c}`"),
            })
        })
        .collect::<Result<_, _>>()?;
    let sig: Vec<Option<usize>> = SIGMA_COLUMNS.iter().map(|c| find(c)).collect();
    let mut out: Vec<TrajectoryRow> = Vec::new();
    for (i, line) in lines.enumerate() {
        let line_no = i + 2;
        let line = line.map_err(io_err)?;
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != cols.len() {
            return Err(CsvError::Line {
                file: file.into(),
                line: line_no,
                message: format!(
                    "{} fields, the header has {} (a truncated line?)",
                    f.len(),
                    cols.len()
                ),
            });
        }
        let bad = |k: usize, what: &str| CsvError::Line {
            file: file.into(),
            line: line_no,
            message: format!(
                "column `{}`: `{}` {what}",
                crate::policy::clip(cols[k]),
                crate::policy::clip(f[k].trim())
            ),
        };
        let num = |k: usize| -> Result<f64, CsvError> {
            f[k].trim()
                .parse::<f64>()
                .map_err(|_| bad(k, "is not a number"))
        };
        let v: Vec<f64> = nav.iter().map(|&k| num(k)).collect::<Result<_, _>>()?;
        let s: Vec<f64> = sig
            .iter()
            .map(|k| k.map_or(Ok(f64::NAN), num))
            .collect::<Result<_, _>>()?;
        // Every value finite, except an attitude or a velocity that is unknown as a whole
        // (NaN roll, pitch and heading, or NaN north, east and down velocity: a reference track
        // without them); each in its unit's range.
        let attitude_unknown = v[7..10].iter().all(|x| x.is_nan());
        let velocity_unknown = v[4..7].iter().all(|x| x.is_nan());
        for (j, &k) in nav.iter().enumerate() {
            let x = v[j];
            if (j >= 7 && attitude_unknown) || ((4..7).contains(&j) && velocity_unknown) {
                continue;
            }
            if !x.is_finite() {
                return Err(bad(k, "is not a finite number"));
            }
            let range = match j {
                1 => Some((-90.0, 90.0)),
                2 => Some((-360.0, 360.0)),
                3 => Some((crate::earth::MIN_HEIGHT, crate::earth::MAX_HEIGHT)),
                4..=6 => Some((-1e5, 1e5)),
                7 | 9 => Some((-360.0, 360.0)),
                8 => Some((-90.0, 90.0)),
                _ => None,
            };
            if let Some((lo, hi)) = range
                && !(lo..=hi).contains(&x)
            {
                return Err(bad(k, &format!("is outside [{lo}, {hi}]")));
            }
        }
        for (j, k) in sig.iter().enumerate() {
            if let Some(k) = *k
                && !(s[j].is_finite() && s[j] >= 0.0)
            {
                return Err(bad(k, "is not a sigma (finite, >= 0)"));
            }
        }
        if let Some(prev) = out.last()
            && v[0] <= prev.t
        {
            return Err(CsvError::Line {
                file: file.into(),
                line: line_no,
                message: format!("time {} s does not increase (previous {} s)", v[0], prev.t),
            });
        }
        let d = |x: f64| x.to_radians();
        out.push(TrajectoryRow {
            t: v[0],
            lat: d(v[1]),
            lon: d(v[2]),
            h: v[3],
            v_ned: [v[4], v[5], v[6]],
            rph: [d(v[7]), d(v[8]), d(v[9])],
            sigma_ned: [s[0], s[1], s[2]],
            sigma_v_ned: [s[3], s[4], s[5]],
            sigma_rph: [d(s[6]), d(s[7]), d(s[8])],
        });
    }
    Ok(out)
}

fn nav_state(r: &TrajectoryRow) -> Option<NavState> {
    let pos = Position::from_lat_lon(r.lat, r.lon, r.h).ok()?;
    Some(NavState::new(
        r.t,
        pos,
        Vec3::new(r.v_ned[0], r.v_ned[1], r.v_ned[2]),
        Euler {
            roll: r.rph[0],
            pitch: r.rph[1],
            yaw: r.rph[2],
        },
        0.0,
    ))
}

/// Write SBET records for `rows`; `time_offset_s` turns mission time into GPS seconds of week.
pub fn write_sbet<W: Write>(
    w: &mut W,
    rows: &[TrajectoryRow],
    time_offset_s: f64,
) -> io::Result<()> {
    let states: Vec<Option<NavState>> = rows.iter().map(nav_state).collect();
    for (k, r) in rows.iter().enumerate() {
        // Body acceleration and rate by central differences of the trajectory (one-sided at
        // the ends).
        let (a, b) = (k.saturating_sub(1), (k + 1).min(rows.len() - 1));
        let (mut acc, mut rate) = ([0.0; 3], [0.0; 3]);
        if let (Some(sa), Some(sb), Some(sk)) = (&states[a], &states[b], &states[k])
            && b > a
        {
            let dt = rows[b].t - rows[a].t;
            let c_bn = sk.c_nb().transpose();
            let dv = Vec3::<crate::frames::N>::new(
                rows[b].v_ned[0] - rows[a].v_ned[0],
                rows[b].v_ned[1] - rows[a].v_ned[1],
                rows[b].v_ned[2] - rows[a].v_ned[2],
            );
            let a_b = c_bn * (dv * (1.0 / dt));
            acc = [a_b.get(0), a_b.get(1), a_b.get(2)];
            let rel = log_so3(&(sa.c_eb().matrix().transpose() * sb.c_eb().matrix())) / dt;
            rate = [rel.x, rel.y, rel.z];
        }
        // Wander frame 0 = NED here (the exported velocities are north/east/down).
        let rec = [
            r.t + time_offset_s,
            r.lat,
            r.lon,
            r.h,
            r.v_ned[0],
            r.v_ned[1],
            r.v_ned[2],
            r.rph[0],
            r.rph[1],
            r.rph[2],
            0.0,
            acc[0],
            acc[1],
            acc[2],
            rate[0],
            rate[1],
            rate[2],
        ];
        for x in rec {
            w.write_all(&x.to_le_bytes())?;
        }
    }
    Ok(())
}

/// Write SMRMSG records for `rows` (sigmas; NaN sigmas are written as NaN).
pub fn write_smrmsg<W: Write>(
    w: &mut W,
    rows: &[TrajectoryRow],
    time_offset_s: f64,
) -> io::Result<()> {
    let arcmin = |x: f64| x.to_degrees() * 60.0;
    for r in rows {
        let rec = std::iter::once(r.t + time_offset_s)
            .chain(r.sigma_ned)
            .chain(r.sigma_v_ned)
            .chain(r.sigma_rph.map(arcmin));
        for x in rec {
            w.write_all(&x.to_le_bytes())?;
        }
    }
    Ok(())
}

/// The header line of [`write_csv`].
pub const CSV_HEADER: &str = "t,lat_deg,lon_deg,h,v_n,v_e,v_d,roll_deg,pitch_deg,heading_deg,\
sigma_n,sigma_e,sigma_d,sigma_v_n,sigma_v_e,sigma_v_d,sigma_roll_deg,sigma_pitch_deg,sigma_heading_deg";

/// Write `rows` as plain CSV (angles in degrees; [`CSV_HEADER`] first).
pub fn write_csv<W: Write>(w: &mut W, rows: &[TrajectoryRow]) -> io::Result<()> {
    writeln!(w, "{CSV_HEADER}")?;
    let d = f64::to_degrees;
    for r in rows {
        // Each group of columns with its decimals.
        let groups: [(&[f64], usize); 8] = [
            (&[r.t], 6),
            (&[d(r.lat), d(r.lon)], 12),
            (&[r.h], 6),
            (&r.v_ned, 6),
            (&r.rph.map(d), 9),
            (&r.sigma_ned, 4),
            (&r.sigma_v_ned, 5),
            (&r.sigma_rph.map(d), 6),
        ];
        let mut sep = "";
        for (values, decimals) in groups {
            for x in values {
                write!(w, "{sep}{x:.decimals$}")?;
                sep = ",";
            }
        }
        writeln!(w)?;
    }
    Ok(())
}

/// Read a file of fixed-size records of `n` little-endian f64 (SBET: 17, SMRMSG: 10).
pub fn read_f64_records(bytes: &[u8], n: usize) -> Result<Vec<Vec<f64>>, String> {
    let size = 8 * n;
    if !bytes.len().is_multiple_of(size) {
        return Err(format!(
            "{} bytes is not a whole number of {size}-byte records",
            bytes.len()
        ));
    }
    Ok(bytes
        .chunks_exact(size)
        .map(|c| {
            c.chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().expect("8")))
                .collect()
        })
        .collect())
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A KML document with the track as a LineString (longitude, latitude, height) and the
/// heights "absolute" (above the ellipsoid, as exported).
pub fn write_kml<W: Write>(w: &mut W, rows: &[TrajectoryRow], name: &str) -> io::Result<()> {
    writeln!(w, r#"<?xml version="1.0" encoding="UTF-8"?>"#)?;
    writeln!(
        w,
        r#"<kml xmlns="http://www.opengis.net/kml/2.2"><Document><name>{}</name>"#,
        xml_escape(name)
    )?;
    writeln!(
        w,
        r#"<Style id="track"><LineStyle><color>ff0000ff</color><width>2</width></LineStyle></Style>"#
    )?;
    writeln!(
        w,
        r##"<Placemark><name>{}</name><styleUrl>#track</styleUrl><LineString><altitudeMode>absolute</altitudeMode><coordinates>"##,
        xml_escape(name)
    )?;
    for r in rows {
        writeln!(
            w,
            "{:.10},{:.10},{:.4}",
            r.lon.to_degrees(),
            r.lat.to_degrees(),
            r.h
        )?;
    }
    writeln!(
        w,
        "</coordinates></LineString></Placemark></Document></kml>"
    )
}

/// A GeoJSON FeatureCollection with the track as a LineString ([lon, lat, h], RFC 7946) and
/// the times as a property. A track that crosses the date line is written as one
/// MultiLineString split there, as RFC 7946 asks.
pub fn write_geojson<W: Write>(w: &mut W, rows: &[TrajectoryRow], name: &str) -> io::Result<()> {
    let mut parts: Vec<Vec<&TrajectoryRow>> = vec![Vec::new()];
    for (k, r) in rows.iter().enumerate() {
        if k > 0 && (r.lon - rows[k - 1].lon).abs() > core::f64::consts::PI {
            parts.push(Vec::new());
        }
        parts.last_mut().expect("part").push(r);
    }
    let coords = |p: &[&TrajectoryRow]| -> String {
        p.iter()
            .map(|r| {
                format!(
                    "[{:.10},{:.10},{:.4}]",
                    r.lon.to_degrees(),
                    r.lat.to_degrees(),
                    r.h
                )
            })
            .collect::<Vec<_>>()
            .join(",")
    };
    let geometry = if parts.len() == 1 {
        format!(
            r#"{{"type":"LineString","coordinates":[{}]}}"#,
            coords(&parts[0])
        )
    } else {
        format!(
            r#"{{"type":"MultiLineString","coordinates":[{}]}}"#,
            parts
                .iter()
                .map(|p| format!("[{}]", coords(p)))
                .collect::<Vec<_>>()
                .join(",")
        )
    };
    let times: Vec<String> = rows.iter().map(|r| format!("{:.6}", r.t)).collect();
    writeln!(
        w,
        r#"{{"type":"FeatureCollection","features":[{{"type":"Feature","properties":{{"name":"{}","t_s":[{}]}},"geometry":{}}}]}}"#,
        name.replace('\\', "\\\\").replace('"', "\\\""),
        times.join(","),
        geometry
    )
}

/// Great-circle distance between two rows' positions at height 0 [m] (for comparisons).
pub fn horizontal_distance(a: &TrajectoryRow, b: &TrajectoryRow) -> f64 {
    crate::nvector::great_circle_angle(&n_from_lat_lon(a.lat, a.lon), &n_from_lat_lon(b.lat, b.lon))
        * 6.371e6
}
