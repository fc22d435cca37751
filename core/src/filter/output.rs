//! `filter.csv` (and later `smoothed.csv`): the `DESIGN.md` columns, then every IMU and sensor
//! error state with its sigma, units in the names.

use std::io::Write;

use super::Filter;
use crate::dataset::csv::write_nav_columns;
use crate::dataset::records::SensorKind;

/// One extra column: name, state index, scale from SI to the named unit.
#[derive(Clone, Debug, PartialEq)]
pub struct Column {
    /// Column name (its sigma is `sigma_<name>`).
    pub name: String,
    /// State index.
    pub index: usize,
    /// Multiply the SI value by this.
    pub scale: f64,
}

/// The extra columns of a filter's layout.
pub fn state_columns(f: &Filter) -> Vec<Column> {
    let l = f.layout();
    let mut out = Vec::new();
    let dph = 180.0 / core::f64::consts::PI * 3600.0;
    let mg = 1.0 / 9.806_65e-3;
    let mut triad = |o: Option<usize>, stem: &str, unit: &str, scale: f64| {
        if let Some(o) = o {
            for (k, ax) in ["x", "y", "z"].iter().enumerate() {
                out.push(Column {
                    name: format!("{stem}_{ax}_{unit}"),
                    index: o + k,
                    scale,
                });
            }
        }
    };
    triad(l.gyro_bias, "gyro_bias", "deg_per_h", dph);
    triad(l.gyro_gm, "gyro_gm_bias", "deg_per_h", dph);
    triad(l.accel_bias, "accel_bias", "mg", mg);
    triad(l.accel_gm, "accel_gm_bias", "mg", mg);
    triad(l.gyro_scale, "gyro_scale_factor", "ppm", 1e6);
    triad(l.accel_scale, "accel_scale_factor", "ppm", 1e6);
    for (j, s) in f.config().sensors.iter().enumerate() {
        let name = &s.info.name;
        if let Some(o) = l.sensor_bias[j] {
            match s.info.kind {
                SensorKind::Dvl => {
                    for (k, ax) in ["x", "y", "z"].iter().enumerate() {
                        out.push(Column {
                            name: format!("{name}_bias_{ax}_mps"),
                            index: o + k,
                            scale: 1.0,
                        });
                    }
                }
                SensorKind::Heading => out.push(Column {
                    name: format!("{name}_bias_deg"),
                    index: o,
                    scale: 180.0 / core::f64::consts::PI,
                }),
                _ => out.push(Column {
                    name: format!("{name}_bias_m"),
                    index: o,
                    scale: 1.0,
                }),
            }
        }
        if let Some(o) = l.sensor_scale[j] {
            out.push(Column {
                name: format!("{name}_scale_factor_ppm"),
                index: o,
                scale: 1e6,
            });
        }
    }
    out
}

/// The header line.
pub fn header(columns: &[Column]) -> String {
    let mut h = String::from(
        "t,lat_deg,lon_deg,h,v_n,v_e,v_d,roll_deg,pitch_deg,heading_deg,sigma_n,sigma_e,sigma_d,sigma_v_n,sigma_v_e,sigma_v_d,sigma_roll_deg,sigma_pitch_deg,sigma_heading_deg",
    );
    for c in columns {
        h.push(',');
        h.push_str(&c.name);
    }
    for c in columns {
        h.push_str(",sigma_");
        h.push_str(&c.name);
    }
    h
}

/// One row for the filter's current state (the covariance should be flushed first).
pub fn write_row<W: Write>(w: &mut W, f: &Filter, columns: &[Column]) -> std::io::Result<()> {
    write_state_row(w, f.nav(), f.estimates(), f.covariance(), columns)
}

/// One row for a state, its error-state estimates and covariance.
pub fn write_state_row<W: Write>(
    w: &mut W,
    nav: &crate::strapdown::NavState,
    est: &nalgebra::DVector<f64>,
    p: &nalgebra::DMatrix<f64>,
    columns: &[Column],
) -> std::io::Result<()> {
    write_nav_columns(w, nav)?;
    let s = super::nav_sigmas(nav, p);
    let d = 180.0 / core::f64::consts::PI;
    write!(
        w,
        ",{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{:.6},{:.6},{:.6}",
        s[0],
        s[1],
        s[2],
        s[3],
        s[4],
        s[5],
        s[6] * d,
        s[7] * d,
        s[8] * d
    )?;
    for c in columns {
        write!(w, ",{:.6e}", est[c.index] * c.scale)?;
    }
    for c in columns {
        write!(w, ",{:.6e}", p[(c.index, c.index)].sqrt() * c.scale)?;
    }
    writeln!(w)
}
