//! `aidnav simulate`: scenario -> `dataset.mcap` + `truth.csv`.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

use aidnav_core::dataset::csv::{TRUTH_HEADER, write_truth_row};
use aidnav_core::dataset::records::Record;
use aidnav_core::dataset::{DatasetError, DatasetWriter};
use aidnav_core::frames::Rot;
use aidnav_core::manifest::{DirLock, Run, lock_dir};
use aidnav_core::sim::builtin;
use aidnav_core::sim::run::simulate;
use aidnav_core::strapdown::NavState;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario file, or the name of a ready-made scenario (see --list).
    #[arg(required_unless_present = "list")]
    scenario: Option<String>,
    /// Output directory (created if needed): dataset.mcap and truth.csv.
    #[arg(short, long, required_unless_present = "list")]
    output: Option<PathBuf>,
    /// List the ready-made scenarios and sensor specifications.
    #[arg(long)]
    list: bool,
    /// Override the scenario's mission length [s].
    #[arg(long)]
    duration_s: Option<f64>,
    /// Override the scenario's seed.
    #[arg(long)]
    seed: Option<u64>,
}

pub use aidnav_core::offline::{Loaded, load};

/// The `description = "..."` line of a TOML text.
fn description(text: &str) -> &str {
    text.lines()
        .find_map(|l| l.strip_prefix("description = "))
        .unwrap_or("")
        .trim_matches('"')
}

fn list() -> Result<()> {
    outln!("ready-made scenarios (aidnav simulate NAME -o DIR):");
    for (name, text) in builtin::SCENARIOS {
        outln!("  {name:<26} {}", description(text));
    }
    outln!("sensor specifications (spec = \"NAME\" in [imu] or [[sensor]]):");
    for (name, text) in builtin::SENSORS {
        outln!("  {name:<26} {}", description(text));
    }
    Ok(())
}

pub fn run(args: &Args) -> Result<ExitCode> {
    if args.list {
        list()?;
        return Ok(ExitCode::SUCCESS);
    }
    let (Some(arg), Some(out)) = (&args.scenario, &args.output) else {
        bail!("a scenario and --output are required");
    };
    let mut loaded = load(arg)?;
    // Its `[estimator]` settings are what `aidnav estimate` takes from the dataset: refused
    // here, not after the dataset is written.
    aidnav_core::offline::setup_loaded(&loaded)?;
    if let Some(d) = args.duration_s {
        // The same check as the live simulator's --duration-s.
        aidnav_service_simulator::set_duration(&mut loaded, d)?;
    }
    if let Some(seed) = args.seed {
        loaded.scenario.seed = seed;
    }
    let mut settings = Vec::new();
    if let Some(d) = args.duration_s {
        settings.push(("duration_s", d.to_string()));
    }
    if let Some(seed) = args.seed {
        settings.push(("seed", seed.to_string()));
    }
    let summary = write_dataset(&loaded, arg, &settings, out, lock_dir(out)?, true)?;
    outln!(
        "{}: {:.1} s simulated: {} IMU samples, {} truth records",
        loaded.scenario.name,
        loaded.scenario.trajectory.duration,
        summary.imu_samples,
        summary.truth_records
    );
    for (s, n) in loaded.scenario.sensors.iter().zip(&summary.measurements) {
        outln!(
            "  {:<16} {:<9} {n} measurements",
            s.info.name,
            s.info.kind.name()
        );
    }
    let mb =
        |name: &str| std::fs::metadata(out.join(name)).map_or(f64::NAN, |m| m.len() as f64 / 1e6);
    outln!(
        "wrote {} ({:.1} MB) and {} ({:.1} MB)",
        out.join("dataset.mcap").display(),
        mb("dataset.mcap"),
        out.join("truth.csv").display(),
        mb("truth.csv")
    );
    Ok(ExitCode::SUCCESS)
}

/// Simulate `loaded` (from `source`, a path or a ready-made name) into `dir/dataset.mcap` and
/// `dir/truth.csv`, with the run's manifest, holding `lock` (the directory's,
/// [`aidnav_core::manifest::lock_dir`]). The files are written as `*.partial` and renamed
/// at the end, so an earlier result is not lost if this run fails.
pub fn write_dataset(
    loaded: &Loaded,
    source: &str,
    settings: &[(&str, String)],
    dir: &Path,
    lock: DirLock,
    progress_bar: bool,
) -> Result<aidnav_core::sim::run::SimSummary> {
    let mut run = Run::with_lock("simulate", dir, lock);
    if Path::new(source).is_file() {
        run.input("scenario", Path::new(source))?;
    } else {
        run.input_text("scenario", &format!("builtin:{source}"), &loaded.text);
    }
    for (k, v) in settings {
        run.setting(k, v);
    }
    let s = &loaded.scenario;
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mcap_tmp = dir.join("dataset.mcap.partial");
    let csv_tmp = dir.join("truth.csv.partial");
    let header = s.dataset_header(Some(&loaded.text));
    let file =
        File::create(&mcap_tmp).with_context(|| format!("creating {}", mcap_tmp.display()))?;
    let mut writer = DatasetWriter::new(BufWriter::new(file), &header)?;
    let mut csv = BufWriter::new(
        File::create(&csv_tmp).with_context(|| format!("creating {}", csv_tmp.display()))?,
    );
    writeln!(csv, "{TRUTH_HEADER}")?;
    let csv_dt = 1.0 / s.truth_csv_rate_hz;
    let mut next_csv = 0.0;
    let bar = if progress_bar && s.trajectory.duration * s.imu_rate_hz > 1e5 {
        let b = ProgressBar::new(1000);
        b.set_style(
            ProgressStyle::with_template("simulating {bar:40} {percent:>3}% eta {eta}")
                .expect("template"),
        );
        b
    } else {
        ProgressBar::hidden()
    };
    let summary = simulate::<DatasetError>(
        s,
        |r| {
            if let Record::Truth(t) = &r
                && t.t >= next_csv - 1e-9
            {
                let state = NavState {
                    t: t.t,
                    c_el: t.c_el,
                    h: t.h,
                    v_eb_l: t.v_eb_l,
                    c_lb: Rot::from_matrix_unchecked(*t.c_lb.matrix()),
                };
                write_truth_row(&mut csv, &state)?;
                next_csv += csv_dt;
            }
            writer.write(&r)?;
            Ok(())
        },
        |f| bar.set_position((f * 1000.0) as u64),
    )
    .with_context(|| format!("simulating {}", s.name))?;
    bar.finish_and_clear();
    writer.finish()?.flush()?;
    csv.flush()?;
    drop(csv);
    fs::rename(&mcap_tmp, dir.join("dataset.mcap"))?;
    fs::rename(&csv_tmp, dir.join("truth.csv"))?;
    let moved = run.finish(
        &["dataset.mcap", "truth.csv"],
        &["dataset.mcap", "truth.csv"],
    )?;
    super::moved_aside(&moved)?;
    Ok(summary)
}
