//! Diagnostic for the car Monte Carlo (`land::car_monte_carlo_*`): per epoch, over the runs, the
//! run-averaged NEES of one group and per component the mean (error/sigma)^2, the signed mean
//! error/sigma and the mean sigma, for filter and smoother. A consistent linear filter gives
//! about 1 and 0 (a standard error of 1/sqrt(runs) on the signed mean); a signed mean that
//! stays away from 0 over many runs is a deterministic error the model does not carry.
//!
//! `cargo run --release -p aidnav-core --example car_mc_components` with, all optional:
//! `SEED0` (5000), `RUNS` (100), `GROUP` (0 position, 1 velocity (default), 2 attitude, 3 gyro
//! bias, 4 accelerometer bias),
//! `EVERY` (1 s), `T0`, `T1` (25 and 40 s), `HEADING_DEG` (the initial heading sigma, 5),
//! `ITERATIONS` (1), `ZERO_INITIAL_ERROR` (set: start every run on the truth, the sigmas kept),
//! `REPLACE` (`old=>new;old2=>new2`: text replacements in the scenario for the simulation only;
//! the filter keeps the model of the unchanged scenario), and `SCENARIO` (another scenario
//! file with the car's initial sigmas; default `config/scenarios/car-gnss.toml`).

use aidnav_core::filter::config::{FilterConfig, InitialSigmas};
use aidnav_core::filter::error_state::NavError;
use aidnav_core::montecarlo::harness::{RunOptions, run_opts};
use aidnav_core::sim::builtin;
use aidnav_core::sim::scenario::{Scenario, Source};
use nalgebra::Vector3;

fn var<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name).map_or(default, |x| {
        x.parse()
            .unwrap_or_else(|_| panic!("{name}: not a number: {x}"))
    })
}

fn main() {
    let path =
        std::env::var("SCENARIO").unwrap_or_else(|_| "config/scenarios/car-gnss.toml".into());
    let path = path.as_str();
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{path}: {e} (paths are from the repository's root)"));
    let parse = |t: &str| Scenario::parse(Source::new(path, t), &builtin::sensor_spec).unwrap();
    let mut sim_text = text.clone();
    if let Ok(r) = std::env::var("REPLACE") {
        for pair in r.split(';') {
            let (a, b) = pair.split_once("=>").expect("REPLACE: old=>new");
            assert!(sim_text.contains(a), "REPLACE: {a:?} is not in {path}");
            sim_text = sim_text.replace(a, b);
        }
    }
    let (model, sim) = (parse(&text), parse(&sim_text));
    let mut cfg = FilterConfig::matching(
        &model,
        InitialSigmas {
            horizontal_m: 2.0,
            vertical_m: 3.0,
            velocity_mps: 0.05,
            level_rad: 0.5f64.to_radians(),
            heading_rad: var("HEADING_DEG", 5.0f64).to_radians(),
        },
    );
    cfg.iterations = var("ITERATIONS", 1);
    let (seed0, runs, g) = (
        var("SEED0", 5000u64),
        var("RUNS", 100u64),
        var("GROUP", 1usize),
    );
    let (every, t0, t1) = (var("EVERY", 1.0), var("T0", 25.0), var("T1", 40.0));
    assert!(g < 5, "GROUP: 0 to 4");
    // Per epoch: time, NEES [filter, smoother], and per component sums of (e/s)^2, e/s, s.
    type Sums = [[[f64; 3]; 3]; 2];
    let mut acc: Vec<(f64, [f64; 2], Sums)> = Vec::new();
    for i in 0..runs {
        let mut o = RunOptions {
            gate: true,
            every_s: every,
            smooth: true,
            ..RunOptions::default()
        };
        if std::env::var_os("ZERO_INITIAL_ERROR").is_some() {
            o.initial_error = Some(NavError::new(
                Vector3::zeros(),
                Vector3::zeros(),
                Vector3::zeros(),
            ));
        }
        let r = run_opts(&sim, &cfg, seed0 + i, o).unwrap();
        let picked = r
            .epochs
            .iter()
            .zip(&r.smoothed)
            .filter(|(e, _)| e.t >= t0 - 1e-9 && e.t <= t1 + 1e-9);
        for (k, (f, s)) in picked.enumerate() {
            if acc.len() <= k {
                acc.push((f.t, [0.0; 2], [[[0.0; 3]; 3]; 2]));
            }
            for (w, e) in [f, s].into_iter().enumerate() {
                acc[k].1[w] += e.nees[g];
                for c in 0..3 {
                    let z = e.error[g][c] / e.sigma[g][c];
                    acc[k].2[w][0][c] += z * z;
                    acc[k].2[w][1][c] += z;
                    acc[k].2[w][2][c] += e.sigma[g][c];
                }
            }
        }
    }
    let n = runs as f64;
    println!(
        "group {g}, seeds {seed0}..{}: t, then for filter and smoother: NEES, (e/s)^2, mean e/s, mean sigma per component",
        seed0 + runs - 1
    );
    for (t, nees, sums) in acc {
        let mut line = format!("t {t:7.2}");
        for (w, who) in ["filter", "smoother"].iter().enumerate() {
            let [sq, z, s] = sums[w].map(|v| v.map(|x| x / n));
            line += &format!(
                " | {who} {:5.2} [{:4.2} {:4.2} {:4.2}] [{:+5.2} {:+5.2} {:+5.2}] [{:.3e} {:.3e} {:.3e}]",
                nees[w] / n,
                sq[0],
                sq[1],
                sq[2],
                z[0],
                z[1],
                z[2],
                s[0],
                s[1],
                s[2]
            );
        }
        println!("{line}");
    }
}
