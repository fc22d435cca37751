//! `aidnav-smoother`: the smoother process (also `aidnav service smoother`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(about = "aidnav smoother process (see aidnav service smoother --help)")]
struct Cli {
    #[command(flatten)]
    args: aidnav_service_smoother::Args,
    /// Log filter (a tracing filter: info, debug, ...); default RUST_LOG, else info.
    #[arg(long)]
    log: Option<String>,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    aidnav_service_common::service_main("smoother", &cli.args.common, cli.log.as_deref(), |stop| {
        aidnav_service_smoother::run(&cli.args, stop)
    })
}
