//! Command-line interface: raw arguments (clap derive) are parsed first, then each command
//! validates them into its own configuration.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// `println!` that returns an error instead of panicking when stdout is closed
/// (`aidnav ... | head -1`); `main` ends quietly on that error.
macro_rules! outln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout(), $($t)*)?;
    }};
}

mod estimate;
mod export;
mod import;
mod live;
mod montecarlo;
mod pipeline;
mod position;
mod preproc;
mod report;
mod service;
mod simulate;
mod strapdown_check;

/// aidnav: aided inertial navigation laboratory after FFI's NavLab.
///
/// Navigation core on WGS-84 with nonsingular (n-vector / wander-azimuth) position, valid at the
/// poles and across the date line.
#[derive(Debug, Parser)]
#[command(name = "aidnav", version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Log filter: a `tracing` filter such as `info`, `debug` or
    /// `info,aidnav_service_aiding=debug` (default: RUST_LOG, else info). `aidnav live` hands
    /// it to its children.
    #[arg(long, global = true)]
    log: Option<String>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Convert a position between latitude/longitude/height, n-vector and ECEF, and print the
    /// local earth model there (normal gravity, radii of curvature, Earth rate).
    ///
    /// Give either --lat-deg/--lon-deg/--h-m, or --ecef-m X Y Z, or --n-vector X Y Z with --h-m.
    Position(position::Args),
    /// Simulate a scenario: integrate the true trajectory and generate the IMU and aiding
    /// measurements with their error models. Writes DIR/dataset.mcap (MCAP, CDR + ros2msg:
    /// opens in Foxglove) and DIR/truth.csv. `--list` shows the ready-made scenarios and
    /// sensor specifications.
    Simulate(simulate::Args),
    /// Estimate position, velocity, attitude and sensor errors from a dataset with the aided
    /// INS error-state Kalman filter (wild-point gating, iterated updates). Writes
    /// DIR/filter.csv, DIR/smoothed.csv, DIR/innovations.csv and DIR/summary.txt. The sensor and error models come from the scenario
    /// stored in the dataset, or from -c (a scenario file: its [estimator] table and, with
    /// [imu], its model; or a file with only an [estimator] table). The initial
    /// state is the scenario's `[initial]` table (lat_deg, lon_deg, h_m, roll_deg, pitch_deg,
    /// heading_deg, v_n_mps) with the `[estimator]` keys start_s and initial_horizontal_sigma_m,
    /// initial_vertical_sigma_m, initial_velocity_sigma_mps, initial_level_sigma_deg,
    /// initial_heading_sigma_deg; `aidnav import` writes them from the alignment or from its
    /// --initial-* flags into DIR/estimator.toml.
    Estimate(estimate::Args),
    /// Export a trajectory (an estimate directory's smoothed.csv, or any trajectory CSV) as
    /// Applanix SBET + SMRMSG, KML, GeoJSON or CSV; the record layouts and units are in the
    /// `aidnav_core::export` documentation.
    Export(export::Args),
    /// Import recorded data into DIR/dataset.mcap, with the reference track as DIR/truth.csv
    /// and the estimator's settings (alignment found in the data, IMU model) as
    /// DIR/estimator.toml, also stored in the dataset.
    Import(Box<import::Args>),
    /// Preprocess a dataset before estimation: unit conversion, time offsets between sensors,
    /// IMU and DVL misalignment, lever arms, robust wild-point removal and decimation, as a
    /// TOML file configures (-c; see `aidnav_core::preproc`; without it the dataset is copied
    /// unchanged, and the log says so). Writes DIR/dataset.mcap (the steps in its header),
    /// DIR/estimator.toml (the stored scenario, updated), DIR/preproc-log.txt and
    /// DIR/changes.csv (every record removed or replaced, and why); DIR must differ from the
    /// input's directory.
    Preproc(preproc::Args),
    /// Write DIR/report.html from an estimate directory: track, errors against +-sigma
    /// (when truth.csv is there), filter versus smoother sigma, innovations with gates and
    /// wild points, sensor-error estimates, and a green/red verdict naming its reasons.
    Report(report::Args),
    /// The whole offline chain on a scenario (default: the ready-made AUV survey): simulate
    /// into DIR/dataset.mcap and DIR/truth.csv, estimate into DIR/filter.csv,
    /// DIR/smoothed.csv, DIR/innovations.csv and DIR/summary.txt, then DIR/report.html.
    Pipeline(pipeline::Args),
    /// Monte Carlo consistency of the filter on a scenario: run-averaged NEES per state group
    /// against 95 % chi-square bounds, and NIS per sensor, over seeded runs in parallel.
    Montecarlo(montecarlo::Args),
    /// Run the strapdown navigation equations on exact analytic IMU increments (stationary at the
    /// equator, at 45 N and exactly at the North Pole; moving east along the equator across the
    /// date line) and print the position and attitude errors against the closed-form truth.
    StrapdownCheck(strapdown_check::Args),
    /// The real-time service: simulator, strapdown, aiding and smoother as four processes
    /// sharing iceoryx2 shared memory, with a live status line; at the end DIR/live-filter.csv
    /// (the real-time filter), the after-mission DIR/filter.csv and DIR/smoothed.csv over the
    /// archive (DIR/archive/), and DIR/report.html. `--mode lock-step` makes the run
    /// deterministic (equal to `aidnav estimate` on the same data).
    Live(live::Args),
    /// Run one real-time process (simulator, strapdown, aiding, smoother) in this process; the
    /// same as the binaries `aidnav-<name>`.
    Service(service::Args),
}

/// Parse the arguments and run the command; an error is printed as one line: its context
/// chain, each cause once.
pub fn main() -> ExitCode {
    // A closed stdout (`| head -1`) ends the program quietly, also where a library prints.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.contains("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(141);
        }
        default_hook(info);
    }));
    let cli = Cli::parse();
    let log = cli.log.clone();
    // The live service and its processes log with time stamps and process names; the
    // one-shot commands as `aidnav: warning: ...` lines.
    let logging = match cli.command {
        Command::Live(_) | Command::Service(_) => aidnav_service_common::init_logging,
        _ => aidnav_service_common::init_cli_logging,
    };
    // The final error goes to stderr directly, not through the log: `--log off` must not hide
    // why a command failed.
    if let Err(e) = logging(log.as_deref()) {
        eprintln!("aidnav: error: {e:#}");
        return ExitCode::from(2);
    }
    let result = match cli.command {
        Command::Position(args) => position::run(&args),
        Command::StrapdownCheck(args) => strapdown_check::run(&args),
        Command::Simulate(args) => simulate::run(&args),
        Command::Estimate(args) => estimate::run(&args),
        Command::Montecarlo(args) => montecarlo::run(&args),
        Command::Pipeline(args) => pipeline::run(&args),
        Command::Export(args) => export::run(&args),
        Command::Report(args) => report::run(&args),
        Command::Import(args) => import::run(&args),
        Command::Preproc(args) => preproc::run(&args),
        Command::Live(args) => live::run(&args, log.as_deref()),
        // Its own frame: signals, parent death, logging under the process's name.
        Command::Service(args) => Ok(service::run(&args, log.as_deref())),
    };
    match result {
        Ok(code) => code,
        Err(err) if broken_pipe(&err) => ExitCode::from(141),
        Err(err) => {
            eprintln!("aidnav: error: {}", one_line(&err));
            ExitCode::from(2)
        }
    }
}

fn broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|e| {
        e.downcast_ref::<std::io::Error>()
            .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// An error chain as one line: `context: cause: cause`, leaving out a cause whose text the
/// message before it already ends with (an error that prints its source and also returns it
/// as `source()`), line breaks replaced, and each part clipped to a readable length.
pub fn one_line(err: &anyhow::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    for e in err.chain() {
        let text = e.to_string().replace(['\n', '\r'], " ");
        let text = text.trim().to_owned();
        if text.is_empty()
            || parts
                .last()
                .is_some_and(|p| p.ends_with(&text) || p == &text)
        {
            continue;
        }
        parts.push(text);
    }
    let line = parts.join(": ");
    // A part is clipped by the reader that made it; this bounds the whole line.
    if line.chars().count() > 2000 {
        let short: String = line.chars().take(2000).collect();
        format!("{short}... ({} bytes in all)", line.len())
    } else {
        line
    }
}

/// The arguments of a command that turns a dataset into an output directory under an optional
/// configuration file (`estimate`, `preproc`); what the file holds and what the directory
/// receives are in each command's description.
#[derive(Debug, clap::Args)]
pub struct DatasetJob {
    /// The dataset (dataset.mcap, as `aidnav simulate`, `import` or `preproc` write it).
    pub dataset: std::path::PathBuf,
    /// The configuration file (see the command's description).
    #[arg(short, long)]
    pub config: Option<std::path::PathBuf>,
    /// Output directory (the files: see the command's description).
    #[arg(short, long)]
    pub output: std::path::PathBuf,
}

/// A dataset opened for reading; errors name the file.
pub fn open_dataset(
    path: &std::path::Path,
) -> anyhow::Result<aidnav_core::dataset::DatasetReader<std::io::BufReader<std::fs::File>>> {
    use anyhow::Context as _;
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    aidnav_core::dataset::DatasetReader::new(std::io::BufReader::new(file))
        .with_context(|| format!("reading {}", path.display()))
}

/// The warnings a finished read collected (damage to indexes and copies), each naming the file.
pub fn warn_dataset<R: std::io::Read>(
    path: &std::path::Path,
    reader: &aidnav_core::dataset::DatasetReader<R>,
) {
    for w in reader.warnings() {
        tracing::warn!("{}: {w}", path.display());
    }
}

/// Tell the user what [`aidnav_core::manifest::Run::finish`] moved aside.
pub fn moved_aside(moved: &[std::path::PathBuf]) -> anyhow::Result<()> {
    for p in moved {
        outln!("moved aside (from an earlier run) {}", p.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::one_line;

    #[derive(Debug, thiserror::Error)]
    #[error("bad magic number")]
    struct Inner;
    #[derive(Debug, thiserror::Error)]
    #[error("bad magic number")]
    struct Outer(#[source] Inner);
    #[derive(Debug, thiserror::Error)]
    #[error("height 1e9 m left the range: {0}")]
    struct Repeats(#[source] Inner2);
    #[derive(Debug, thiserror::Error)]
    #[error("left the range")]
    struct Inner2;

    #[test]
    fn an_error_chain_is_one_line_without_repetition() {
        let e = anyhow::Error::new(Outer(Inner)).context("reading x.mcap");
        assert_eq!(one_line(&e), "reading x.mcap: bad magic number");
        let e = anyhow::Error::new(Repeats(Inner2)).context("at t = 1 s");
        assert_eq!(
            one_line(&e),
            "at t = 1 s: height 1e9 m left the range: left the range"
        );
        let e = anyhow::anyhow!("two\nlines").context("c");
        assert_eq!(one_line(&e), "c: two lines");
        let e = anyhow::anyhow!("{}", "x".repeat(5000));
        assert!(one_line(&e).len() < 2100);
    }
}
