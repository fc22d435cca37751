//! `aidnav-simulator`: the simulator process (also `aidnav service simulator`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(about = "aidnav simulator process (see aidnav service simulator --help)")]
struct Cli {
    #[command(flatten)]
    args: aidnav_service_simulator::Args,
    /// Log filter (a tracing filter: info, debug, ...); default RUST_LOG, else info.
    #[arg(long)]
    log: Option<String>,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    aidnav_service_common::service_main("simulator", &cli.args.common, cli.log.as_deref(), |stop| {
        aidnav_service_simulator::run(&cli.args, stop)
    })
}
