//! `aidnav-foxglove`: the Foxglove live view process (also `aidnav service foxglove`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(about = "aidnav Foxglove live view (see aidnav service foxglove --help)")]
struct Cli {
    #[command(flatten)]
    args: aidnav_service_foxglove::Args,
    /// Log filter (a tracing filter: info, debug, ...); default RUST_LOG, else info.
    #[arg(long)]
    log: Option<String>,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    aidnav_service_common::service_main("foxglove", &cli.args.common, cli.log.as_deref(), |stop| {
        aidnav_service_foxglove::run(&cli.args, stop)
    })
}
