//! `aidnav`: aided inertial navigation laboratory (see `aidnav --help`).

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
