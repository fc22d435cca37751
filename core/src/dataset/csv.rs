//! CSV output with the columns of `DESIGN.md`: `t, lat_deg, lon_deg, h, v_n, v_e, v_d,
//! roll_deg, pitch_deg, heading_deg`, then for estimates the sigmas, for truth the ECEF
//! position `x_e, y_e, z_e`.

use std::io::Write;

use crate::strapdown::NavState;

/// Header of `truth.csv`.
pub const TRUTH_HEADER: &str =
    "t,lat_deg,lon_deg,h,v_n,v_e,v_d,roll_deg,pitch_deg,heading_deg,x_e,y_e,z_e";

/// Write the navigation columns (without a trailing newline) of one state.
pub fn write_nav_columns<W: Write>(w: &mut W, s: &NavState) -> std::io::Result<()> {
    let pos = s.position();
    let (lat, lon) = pos.lat_lon();
    let v = s.v_eb_n();
    let e = s.euler_nb();
    write!(
        w,
        "{:.6},{:.12},{:.12},{:.6},{:.6},{:.6},{:.6},{:.9},{:.9},{:.9}",
        s.t,
        lat.to_degrees(),
        lon.to_degrees(),
        s.h,
        v.get(0),
        v.get(1),
        v.get(2),
        e.roll.to_degrees(),
        e.pitch.to_degrees(),
        e.yaw.to_degrees()
    )
}

/// Write one `truth.csv` row.
pub fn write_truth_row<W: Write>(w: &mut W, s: &NavState) -> std::io::Result<()> {
    write_nav_columns(w, s)?;
    let r = s.r_eb_e();
    writeln!(w, ",{:.4},{:.4},{:.4}", r.get(0), r.get(1), r.get(2))
}
