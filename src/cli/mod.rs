//! Command-line interface: raw arguments (clap derive) are parsed first, then each command
//! validates them into its own configuration.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod position;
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
    /// Run the strapdown navigation equations on exact analytic IMU increments (stationary at the
    /// equator, at 45 N and exactly at the North Pole; moving east along the equator across the
    /// date line) and print the position and attitude errors against the closed-form truth.
    StrapdownCheck(strapdown_check::Args),
}

/// Parse the arguments and run the command; errors are printed with their context chain.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Position(args) => position::run(&args),
        Command::StrapdownCheck(args) => strapdown_check::run(&args),
        Command::Simulate(args) => simulate::run(&args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("aidnav: error: {err:#}");
            ExitCode::from(2)
        }
    }
}
