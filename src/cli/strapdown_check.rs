//! `aidnav strapdown-check`: the navigation equations against closed-form motions.

use anyhow::{Context, Result, bail};
use std::process::ExitCode;

use aidnav_core::analytic::AnalyticMotion;
use aidnav_core::rotation::Euler;
use aidnav_core::strapdown::Strapdown;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Length of each run [h].
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    hours: f64,
    /// IMU rate [Hz].
    #[arg(long, default_value_t = 100.0, allow_hyphen_values = true)]
    rate_hz: f64,
    /// Speed of the equator run [m/s].
    #[arg(long, default_value_t = 200.0, allow_hyphen_values = true)]
    speed_mps: f64,
    /// Exit with status 1 if any run exceeds 1 cm in position or 1e-6 rad in attitude.
    #[arg(long)]
    strict: bool,
}

pub fn run(args: &Args) -> Result<ExitCode> {
    if !(args.hours > 0.0 && args.hours <= 48.0) {
        bail!("--hours must be in (0, 48], got {}", args.hours);
    }
    if !(args.rate_hz >= 1.0 && args.rate_hz <= 10_000.0) {
        bail!("--rate-hz must be in [1, 10000], got {}", args.rate_hz);
    }
    let dt = 1.0 / args.rate_hz;
    let steps = (args.hours * 3600.0 * args.rate_hz).round() as u64;
    let cases = [
        (
            "stationary, equator",
            AnalyticMotion::stationary(
                0.0,
                10f64.to_radians(),
                0.0,
                Euler::from_deg(2.0, -3.0, 30.0),
                0.0,
            ),
        ),
        (
            "stationary, 45 N",
            AnalyticMotion::stationary(
                45f64.to_radians(),
                -170f64.to_radians(),
                100.0,
                Euler::from_deg(10.0, 5.0, 120.0),
                0.7,
            ),
        ),
        (
            "stationary, North Pole",
            AnalyticMotion::stationary(
                90f64.to_radians(),
                0.0,
                0.0,
                Euler::from_deg(-5.0, 8.0, 200.0),
                0.4,
            ),
        ),
        (
            "east along the equator",
            AnalyticMotion::east_along_equator(
                179.5f64.to_radians(),
                args.speed_mps,
                Euler::from_deg(3.0, -2.0, 80.0),
                0.25,
            ),
        ),
    ];
    outln!(
        "{} h at {} Hz ({} steps per run), exact increments, free vertical channel",
        args.hours,
        args.rate_hz,
        steps
    );
    outln!(
        "{:<26} {:>14} {:>14} {:>14}",
        "case",
        "horizontal_m",
        "vertical_m",
        "attitude_rad"
    );
    let mut all_ok = true;
    for (name, motion) in cases {
        let motion = motion.with_context(|| format!("setting up case '{name}'"))?;
        let mut sd = Strapdown::new(motion.initial);
        let inc = motion.increment(dt);
        for _ in 0..steps {
            sd.step(&inc).with_context(|| format!("case '{name}'"))?;
        }
        let e = motion.errors(sd.state());
        let ok = e.horizontal_m < 0.01 && e.vertical_m < 0.01 && e.attitude_rad < 1e-6;
        all_ok &= ok;
        outln!(
            "{:<26} {:>14.3e} {:>14.3e} {:>14.3e} {}",
            name,
            e.horizontal_m,
            e.vertical_m,
            e.attitude_rad,
            if ok { "ok" } else { "FAIL" }
        );
    }
    Ok(if args.strict && !all_ok {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}
