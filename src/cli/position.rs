//! `aidnav position`: position conversions and the local earth model.

use anyhow::{Context, Result, bail};
use std::process::ExitCode;

use aidnav_core::earth::{Ellipsoid, earth_rate_l, normal_gravity_ne};
use aidnav_core::frames::{E, Vec3};
use aidnav_core::nvector::{Position, c_el_from_n_and_wander};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Geodetic latitude [deg].
    #[arg(long, allow_hyphen_values = true)]
    lat_deg: Option<f64>,
    /// Longitude [deg].
    #[arg(long, allow_hyphen_values = true)]
    lon_deg: Option<f64>,
    /// Height above the WGS-84 ellipsoid [m] (with --lat-deg/--lon-deg or --n-vector).
    #[arg(long, allow_hyphen_values = true)]
    h_m: Option<f64>,
    /// ECEF position X Y Z [m].
    #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], allow_hyphen_values = true)]
    ecef_m: Option<Vec<f64>>,
    /// n-vector X Y Z (normalised here).
    #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], allow_hyphen_values = true)]
    n_vector: Option<Vec<f64>>,
}

pub fn run(args: &Args) -> Result<ExitCode> {
    let pos = match (&args.lat_deg, &args.lon_deg, &args.ecef_m, &args.n_vector) {
        (Some(lat), Some(lon), None, None) => {
            let h = args
                .h_m
                .context("--h-m is required with --lat-deg/--lon-deg")?;
            if !(lat.is_finite() && lat.abs() <= 90.0) {
                bail!("--lat-deg {lat} is beyond +-90 deg");
            }
            if !lon.is_finite() {
                bail!("--lon-deg {lon} is not a finite number");
            }
            // Longitude taken into (-180, 180] explicitly, and said so.
            let norm = normalise_lon_deg(*lon);
            if norm != *lon {
                outln!("note: --lon-deg {lon} is taken as {norm} (longitude within (-180, 180])");
            }
            Position::from_lat_lon(lat.to_radians(), norm.to_radians(), h)
                .context("invalid --lat-deg/--lon-deg/--h-m")?
        }
        (None, None, Some(p), None) => {
            if args.h_m.is_some() {
                bail!("--h-m does not go with --ecef-m (the height follows from the ECEF vector)");
            }
            Position::from_ecef(&Vec3::<E>::new(p[0], p[1], p[2])).context("invalid --ecef-m")?
        }
        (None, None, None, Some(n)) => {
            let h = args.h_m.context("--h-m is required with --n-vector")?;
            Position::from_n(nalgebra::Vector3::new(n[0], n[1], n[2]), h)
                .context("invalid --n-vector/--h-m")?
        }
        _ => bail!(
            "give exactly one of: --lat-deg and --lon-deg (with --h-m), --ecef-m X Y Z, \
             or --n-vector X Y Z (with --h-m)"
        ),
    };
    let (lat, lon) = pos.lat_lon();
    let p = pos.ecef();
    let n = pos.n_eb_e;
    let sin_lat = n.get(2);
    let radii = Ellipsoid::WGS84.radii(sin_lat);
    let omega_l = earth_rate_l(&c_el_from_n_and_wander(&n, 0.0));
    outln!("lat_deg            {:.12}", lat.to_degrees());
    outln!("lon_deg            {:.12}", lon.to_degrees());
    outln!("h_m                {:.6}", pos.h);
    outln!(
        "n_eb_e             [{:.15}, {:.15}, {:.15}]",
        n.get(0),
        n.get(1),
        n.get(2)
    );
    outln!(
        "r_eb_e_m           [{:.6}, {:.6}, {:.6}]",
        p.get(0),
        p.get(1),
        p.get(2)
    );
    let (g_n, g_d) = normal_gravity_ne(sin_lat, pos.h);
    outln!("gravity_mps2       {:.10}", g_n.hypot(g_d));
    outln!("gravity_ned_mps2   [{g_n:.10}, 0, {g_d:.10}]");
    outln!("r_meridian_m       {:.4}", radii.meridian);
    outln!("r_transverse_m     {:.4}", radii.transverse);
    outln!(
        "omega_ie_n_rad_s   [{:.6e}, {:.6e}, {:.6e}]",
        omega_l.get(0),
        omega_l.get(1),
        omega_l.get(2)
    );
    Ok(ExitCode::SUCCESS)
}

/// A longitude in degrees taken into (-180, 180].
fn normalise_lon_deg(lon: f64) -> f64 {
    let x = lon.rem_euclid(360.0);
    if x > 180.0 { x - 360.0 } else { x }
}
