//! `fil`: the command-line front end of the FIL toolkit.
//!
//! Every subcommand is a thin layer over the library crates (`fil-formats`, `fil-sim`, `fil-train`):
//! it parses arguments, opens the input artifacts, calls the library and writes the output artifacts.
//! Logs go to stderr, data to files or stdout.

mod pipeline;

use clap::{Parser, Subcommand};

/// Federated Imitation Learning toolkit.
#[derive(Parser, Debug)]
#[command(name = "fil", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run a pipeline file make-style, with a content-hash cache.
    Run(pipeline::RunArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Run(args) => pipeline::run(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
