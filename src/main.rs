//! `aidnav`: aided inertial navigation laboratory (see `aidnav --help`).

mod cli;
mod report;

fn main() -> std::process::ExitCode {
    cli::main()
}
