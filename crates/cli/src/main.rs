//! The `convposecnn` command-line program: the only place besides xtask that parses arguments and prints.
#![allow(
    clippy::print_stdout,
    clippy::print_stderr,
    reason = "the CLI is the user-facing printer"
)]

fn main() {
    eprintln!("convposecnn: no subcommands are available yet");
    std::process::exit(2);
}
