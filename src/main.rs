//! The `mandoline` command: parses arguments, installs the logger, calls the
//! library, prints, and maps failures to exit codes.

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
