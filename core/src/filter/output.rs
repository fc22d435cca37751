//! `filter.csv` and `smoothed.csv`: the `DESIGN.md` columns (time, position, velocity,
//! attitude, their sigmas), then `flags` (the bits of [`super::estimator::flags`]: what
//! happened since the previous row), then every IMU and sensor error state with its sigma,
//! units in the names.

use std::io::Write;

use nalgebra::{DMatrix, DVector};

use super::engine::state_nav_sigmas;
use super::layout::{BiasStates, Block3, Scalar, StateLayout};
use crate::dataset::csv::write_nav_columns;
use crate::dataset::records::SensorKind;
use crate::strapdown::NavState;

/// One extra column: name, state, scale from SI to the named unit.
#[derive(Clone, Debug, PartialEq)]
pub struct Column {
    /// Column name (its sigma is `sigma_<name>`).
    pub name: String,
    /// The state.
    pub state: Scalar,
    /// Multiply the SI value by this.
    pub scale: f64,
}

/// The extra columns of a filter's layout, for the sensors of its configuration.
pub fn state_columns(f: &super::Filter) -> Vec<Column> {
    layout_columns(
        f.layout(),
        &f.config()
            .sensors
            .iter()
            .map(|s| (s.info.name.clone(), s.info.kind))
            .collect::<Vec<_>>(),
    )
}

/// The extra columns of a layout; `sensors` are the sensors' names and kinds in order.
pub fn layout_columns(l: &StateLayout, sensors: &[(String, SensorKind)]) -> Vec<Column> {
    let mut out = Vec::new();
    let dph = 180.0 / core::f64::consts::PI * 3600.0;
    let mg = 1.0 / 9.806_65e-3;
    let deg = 180.0 / core::f64::consts::PI;
    fn triad(out: &mut Vec<Column>, b: Option<Block3>, stem: &str, unit: &str, scale: f64) {
        if let Some(b) = b {
            for (ax, state) in ["x", "y", "z"].iter().zip(b.scalars()) {
                out.push(Column {
                    name: format!("{stem}_{ax}_{unit}"),
                    state,
                    scale,
                });
            }
        }
    }
    triad(&mut out, l.gyro_bias, "gyro_bias", "deg_per_h", dph);
    triad(&mut out, l.gyro_gm, "gyro_gm_bias", "deg_per_h", dph);
    triad(&mut out, l.accel_bias, "accel_bias", "mg", mg);
    triad(&mut out, l.accel_gm, "accel_gm_bias", "mg", mg);
    triad(&mut out, l.gyro_scale, "gyro_scale_factor", "ppm", 1e6);
    triad(&mut out, l.accel_scale, "accel_scale_factor", "ppm", 1e6);
    for ((name, kind), st) in sensors.iter().zip(&l.sensors) {
        match st.bias {
            Some(BiasStates::Vector(b)) => {
                triad(&mut out, Some(b), &format!("{name}_bias"), "mps", 1.0);
            }
            Some(BiasStates::Scalar(s)) => {
                let (unit, scale) = match kind {
                    SensorKind::Heading => ("deg", deg),
                    _ => ("m", 1.0),
                };
                out.push(Column {
                    name: format!("{name}_bias_{unit}"),
                    state: s,
                    scale,
                });
            }
            None => {}
        }
        if let Some(s) = st.scale {
            out.push(Column {
                name: format!("{name}_scale_factor_ppm"),
                state: s,
                scale: 1e6,
            });
        }
        triad(
            &mut out,
            st.mounting,
            &format!("{name}_mounting"),
            "deg",
            deg,
        );
        triad(&mut out, st.lever, &format!("{name}_lever_arm"), "m", 1.0);
    }
    out
}

/// The header line.
pub fn header(columns: &[Column]) -> String {
    let mut h = String::from(
        "t,lat_deg,lon_deg,h,v_n,v_e,v_d,roll_deg,pitch_deg,heading_deg,sigma_n,sigma_e,sigma_d,sigma_v_n,sigma_v_e,sigma_v_d,sigma_roll_deg,sigma_pitch_deg,sigma_heading_deg,flags",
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

/// One row for a state, its error-state estimates, covariance (full, or only its diagonal
/// outside the navigation blocks) and flags.
pub fn write_state_row<W: Write>(
    w: &mut W,
    layout: &StateLayout,
    nav: &NavState,
    est: &DVector<f64>,
    p: &DMatrix<f64>,
    flags: u32,
    columns: &[Column],
) -> std::io::Result<()> {
    write_nav_columns(w, nav)?;
    let s = state_nav_sigmas(layout, nav, p);
    let d = 180.0 / core::f64::consts::PI;
    write!(
        w,
        ",{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{:.6},{:.6},{:.6},{flags}",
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
        write!(w, ",{:.6e}", c.state.get(est) * c.scale)?;
    }
    for c in columns {
        write!(w, ",{:.6e}", c.state.var(p).sqrt() * c.scale)?;
    }
    writeln!(w)
}
