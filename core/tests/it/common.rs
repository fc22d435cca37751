//! Helpers the test modules share: a scenario from text, simulation into memory, a filter
//! started from the truth, the 3-sigma score of a run, the usual initial sigmas.

use aidnav_core::dataset::records::Record;
use aidnav_core::filter::{Filter, FilterConfig, InitialSigmas, with_error};
use aidnav_core::montecarlo::harness::{Epoch, draw_initial_error};
use aidnav_core::sim::builtin;
use aidnav_core::sim::scenario::{Scenario, ScenarioError, Source};
use aidnav_core::sim::trajectory::TrajectorySimulator;

/// A scenario's opening: its seed and length, and its `[initial]` table: the start at
/// latitude, longitude [deg] and height [m] `at`, attitude `rph_deg`, velocity `v_n_mps`.
pub fn head(
    seed: u64,
    duration_s: f64,
    at: [f64; 3],
    rph_deg: [f64; 3],
    v_n_mps: [f64; 3],
) -> String {
    let ([lat, lon, h], [roll, pitch, heading]) = (at, rph_deg);
    format!(
        "seed = {seed}\nduration_s = {duration_s:?}\n[initial]\nlat_deg = {lat:?}\nlon_deg = {lon:?}\n\
         h_m = {h:?}\nroll_deg = {roll:?}\npitch_deg = {pitch:?}\nheading_deg = {heading:?}\n\
         v_n_mps = {v_n_mps:?}\n"
    )
}

/// A scenario from its text (named `test.toml` in errors), with the built-in specifications.
pub fn try_parse(text: &str) -> Result<Scenario, ScenarioError> {
    Scenario::parse(Source::new("test.toml", text), &builtin::sensor_spec)
}

/// [`try_parse`] of a scenario the test expects to be valid.
pub fn parse(text: &str) -> Scenario {
    try_parse(text).unwrap_or_else(|e| panic!("{e}"))
}

/// A filter with `cfg` started at the scenario's true initial state plus the initial error
/// drawn for `seed` (the same draw as `aidnav estimate` and the Monte Carlo run of that seed).
pub fn filter_from_truth(s: &Scenario, cfg: &FilterConfig, seed: u64) -> Filter {
    let truth0 = TrajectorySimulator::new(s.trajectory.clone(), s.max_substep_s)
        .truth()
        .nav_state();
    Filter::new(
        with_error(&truth0, &draw_initial_error(seed, &cfg.initial)),
        cfg.clone(),
    )
}

/// Simulate into memory.
pub fn simulate(s: &Scenario) -> Vec<Record> {
    let mut out = Vec::new();
    aidnav_core::sim::run::simulate::<std::convert::Infallible>(
        s,
        |r| {
            out.push(r);
            Ok(())
        },
        |_| {},
    )
    .unwrap();
    out
}

/// Fraction of component errors (position, velocity, attitude) within 3 sigma.
pub fn within_3_sigma(epochs: &[Epoch]) -> f64 {
    within_3_sigma_of(epochs, 0..3)
}

/// The same over the state groups `groups` (0 position, 1 velocity, 2 attitude).
pub fn within_3_sigma_of(epochs: &[Epoch], groups: std::ops::Range<usize>) -> f64 {
    let (mut n, mut inside) = (0, 0);
    for e in epochs {
        for g in groups.clone() {
            for k in 0..3 {
                n += 1;
                inside += usize::from(e.error[g][k].abs() <= 3.0 * e.sigma[g][k]);
            }
        }
    }
    inside as f64 / n as f64
}

/// Initial sigmas of a filter started near the truth: 2 m horizontal, 0.5 m vertical,
/// 0.05 m/s, 0.5 deg level, 2 deg heading.
pub fn sigmas() -> InitialSigmas {
    InitialSigmas {
        horizontal_m: 2.0,
        vertical_m: 0.5,
        velocity_mps: 0.05,
        level_rad: 0.5f64.to_radians(),
        heading_rad: 2f64.to_radians(),
    }
}
