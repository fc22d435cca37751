//! `aidnav montecarlo`: consistency statistics over many seeded runs.

use std::fs;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

use aidnav_core::filter::FilterConfig;
use aidnav_core::filter::settings::EstimatorSettings;
use aidnav_core::montecarlo::{McOptions, monte_carlo};
use aidnav_core::sim::scenario::Source;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario file or ready-made scenario name.
    scenario: String,
    /// Number of runs (seeds seed, seed + 1, ...).
    #[arg(long, default_value_t = 30)]
    runs: usize,
    /// First seed (default: the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    /// Worker threads (default: the number of cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Scoring interval [s].
    #[arg(long, default_value_t = 5.0)]
    every_s: f64,
    /// Estimator settings file ([estimator] table); default: the scenario's.
    #[arg(short, long)]
    config: Option<PathBuf>,
    /// Write montecarlo.csv (run-averaged NEES per group at every epoch) here.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Score the filter only (no smoother).
    #[arg(long)]
    no_smooth: bool,
}

pub fn run(args: &Args) -> Result<ExitCode> {
    if args.runs < 2 || args.runs > 100_000 {
        bail!("--runs must be in 2..=100000, got {}", args.runs);
    }
    if args.every_s.is_nan() || args.every_s <= 0.0 {
        bail!("--every-s must be positive");
    }
    let loaded = super::simulate::load(&args.scenario)?;
    let base = FilterConfig::matching(
        &loaded.scenario,
        aidnav_core::filter::settings::DEFAULT_INITIAL,
    );
    let (file, text) = match &args.config {
        Some(p) => (
            p.display().to_string(),
            fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
        ),
        None => (args.scenario.clone(), loaded.text.clone()),
    };
    let settings = EstimatorSettings::parse(Source::new(&file, &text), &base)?;
    if let Some(r) = &settings.rest {
        return Err(aidnav_core::sim::scenario::ScenarioError {
            file: r.file.clone(),
            line: Some(r.line),
            key: "estimator.rest".into(),
            message: "`aidnav montecarlo` does not run the standstill detector: give the scenario a ZARU sensor (its simulated rest stream) instead, or estimate a simulated dataset with `aidnav estimate`".into(),
        }
        .into());
    }
    // The output directory is taken before the runs, not after them (a busy directory then
    // wasted the whole computation).
    let lock = args
        .output
        .as_ref()
        .map(|d| aidnav_core::manifest::lock_dir(d))
        .transpose()?;
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let seed = args.seed.unwrap_or(loaded.scenario.seed);
    let bar = ProgressBar::new(args.runs as u64);
    bar.set_style(
        ProgressStyle::with_template("runs {bar:40} {pos}/{len} eta {eta}").expect("template"),
    );
    let o = McOptions {
        runs: args.runs,
        seed0: seed,
        threads,
        every_s: args.every_s,
        smooth: !args.no_smooth,
    };
    let mc = monte_carlo(&loaded.scenario, &settings.filter, o, &|n| {
        bar.set_position(n as u64)
    })?;
    bar.finish_and_clear();
    outln!(
        "{}: {} runs, {} epochs every {} s",
        loaded.scenario.name,
        mc.runs,
        mc.times.len(),
        args.every_s
    );
    outln!("run-averaged NEES against the two-sided 95 % chi-square bounds:");
    outln!(
        "  {:<11} {:>7} {:>7} {:>8} {:>7} {:>7} {:>6}",
        "group",
        "lower",
        "upper",
        "inside",
        "below",
        "above",
        "mean"
    );
    let mut ok = true;
    for (which, g) in mc.tagged_groups() {
        let mean = g.mean_nees.iter().sum::<f64>() / g.mean_nees.len().max(1) as f64;
        outln!(
            "  {which:<8} {:<11} {:>7.3} {:>7.3} {:>7.1}% {:>6.1}% {:>6.1}% {:>6.3}",
            g.name,
            g.bounds.0,
            g.bounds.1,
            g.inside * 100.0,
            g.below * 100.0,
            g.above * 100.0,
            mean
        );
        if ["position", "velocity", "attitude"].contains(&g.name) {
            ok &= g.inside >= 0.9;
        }
    }
    if !mc.smoother_groups.is_empty() {
        outln!(
            "largest relative excess of a smoothed variance over the filter's a posteriori one: {:.1e} ({})",
            mc.smoothed_excess,
            if mc.smoothed_excess <= 1e-9 {
                "smoothed sigma <= filter sigma everywhere"
            } else {
                "SMOOTHED ABOVE FILTER"
            }
        );
    }
    outln!("NIS per sensor (mean NIS / dimension, 1 when consistent):");
    for n in &mc.nis {
        outln!(
            "  {:<11} {:>7.4} (95 % bounds {:.4}..{:.4}), {} used, {} gated",
            n.name,
            n.normalized,
            n.bounds.0,
            n.bounds.1,
            n.used,
            n.gated
        );
    }
    outln!(
        "verdict: {}",
        if ok {
            "consistent (position, velocity, attitude inside the bounds for >= 90 % of epochs)"
        } else {
            "NOT consistent"
        }
    );
    if let Some(dir) = &args.output {
        let lock = match lock {
            Some(l) => l,
            None => aidnav_core::manifest::lock_dir(dir)?,
        };
        let mut w = std::io::BufWriter::new(fs::File::create(dir.join("montecarlo.csv"))?);
        write!(w, "t")?;
        for g in &mc.groups {
            write!(w, ",nees_{}", g.name.replace(' ', "_"))?;
        }
        for g in &mc.smoother_groups {
            write!(w, ",smoothed_nees_{}", g.name.replace(' ', "_"))?;
        }
        writeln!(w)?;
        for (k, t) in mc.times.iter().enumerate() {
            write!(w, "{t}")?;
            for g in mc.groups.iter().chain(&mc.smoother_groups) {
                write!(w, ",{:.5}", g.mean_nees[k])?;
            }
            writeln!(w)?;
        }
        w.flush()?;
        drop(w);
        let mut run = aidnav_core::manifest::Run::with_lock("montecarlo", dir, lock);
        run.setting("scenario", &args.scenario);
        run.setting("runs", args.runs);
        let moved = run.finish(&["montecarlo.csv"], &["montecarlo.csv"])?;
        outln!("wrote {}", dir.join("montecarlo.csv").display());
        super::moved_aside(&moved)?;
    }
    Ok(ExitCode::SUCCESS)
}
