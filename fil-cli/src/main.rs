//! `fil`: the command-line front end of the FIL toolkit.
//!
//! Every subcommand is a thin layer over the library crates (`fil-steps` for the FIL steps, over
//! `fil-formats`, `fil-sim`, `fil-train` and `fil-exchange`): it parses arguments, shows progress
//! and reports errors with their context.
//! Logs go to stderr, data to files or stdout.

mod args;
mod cmd;
mod pipeline;
mod plot;
mod preview;
mod progress;

use clap::{Parser, Subcommand};

/// Federated Imitation Learning toolkit: robots with different sensors learn from each other
/// without sharing raw data.
#[derive(Parser, Debug)]
#[command(name = "fil", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Do not compare the stored hashes of the models and datasets this command reads with their
    /// contents (model_hash, metadata_hash, content_hash), and say so; structure, sizes and values
    /// are still checked. Also lets export-weights export a model that stores no hashes.
    #[arg(long, global = true)]
    no_verify: bool,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Drive the expert through a generated world and write an MCAP episode log.
    Record(cmd::record::RecordArgs),
    /// Re-render recorded moments into a Parquet frame dataset (one or several sensors).
    Render(cmd::render::RenderArgs),
    /// Behavioural cloning on a robot's private data (role `private`).
    TrainLocal(fil_steps::train::TrainLocalArgs),
    /// Keep only the parameters that leave the robot (the upload to the cloud).
    ExportWeights(fil_steps::export::ExportArgs),
    /// Label the cloud's scenes with the fused (median) outputs of the uploaded models.
    FuseLabel(fil_steps::fuse::FuseArgs),
    /// Train the cloud's guide policy for one sensor on fused labels (role `guide`).
    TrainGuide(fil_steps::train::TrainGuideArgs),
    /// Layer transfer from a guide (conv frozen), or the from-scratch baseline.
    Transfer(fil_steps::train::TransferArgs),
    /// The cloud of online FIL on an exchange: ack uploads, fuse, publish guide generations.
    Cloud(cmd::cloud::CloudArgs),
    /// One robot of online FIL on an exchange: train, upload every q rounds, take a guide, transfer.
    Robot(fil_steps::robot::RobotArgs),
    /// Closed-loop drives scored challenge by challenge.
    Evaluate(cmd::evaluate::EvaluateArgs),
    /// The paper's tables and figures from a folder of results.
    Report(cmd::report::ReportArgs),
    /// PNG contact sheet of world styles × weathers (RGB | depth | semantic).
    Preview(cmd::preview::PreviewArgs),
    /// Describe any FIL artifact.
    Inspect(cmd::inspect::InspectArgs),
    /// Run a pipeline file make-style, with a content-hash cache.
    Run(pipeline::RunArgs),
    /// Throughput benchmarks.
    Bench(cmd::bench::BenchArgs),
}

/// Keeps large freed blocks in glibc's heap instead of unmapping them: training and inference
/// allocate and free the same layer-sized buffers (megabytes) every batch, and fresh mappings
/// cost a page fault per 4 KiB on first touch plus cross-CPU TLB flushes on release.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_large_blocks() {
    extern "C" {
        fn mallopt(param: i32, value: i32) -> i32;
    }
    const M_TRIM_THRESHOLD: i32 = -1;
    const M_MMAP_THRESHOLD: i32 = -3;
    // SAFETY: mallopt only changes allocator tunables; called before any thread is started.
    unsafe {
        // 32 MiB is the largest mmap threshold glibc accepts on 64-bit.
        mallopt(M_MMAP_THRESHOLD, 32 << 20);
        mallopt(M_TRIM_THRESHOLD, 512 << 20);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_large_blocks() {}

/// A step of the library, its error as the CLI reports errors.
fn step(r: fil_steps::Result<()>) -> anyhow::Result<()> {
    Ok(r?)
}

/// Dies quietly of SIGPIPE when the reader of stdout goes away (`fil inspect ... | head`), as the
/// standard Unix tools do; Rust ignores the signal by default, which turns every later `println!`
/// into a panic.
#[cfg(unix)]
fn default_sigpipe() {
    // SAFETY: restores the default disposition of one signal, before any thread is started.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

#[cfg(not(unix))]
fn default_sigpipe() {}

fn main() -> std::process::ExitCode {
    default_sigpipe();
    keep_large_blocks();
    // candle's elementwise thread pool spins while rayon (gemm, the conv kernels) works; on small
    // machines one elementwise thread is markedly faster. An explicit setting wins.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    let cli = Cli::parse();
    progress::install();
    if cli.no_verify {
        fil_formats::hash::skip_hash_checks();
        fil_steps::progress::log(
            "--no-verify: not checking the stored hashes of the models and datasets read \
(their structure, sizes and values still are)",
        );
    }
    let result = match &cli.command {
        Command::Record(a) => cmd::record::run(a),
        Command::Render(a) => cmd::render::run(a),
        Command::TrainLocal(a) => step(fil_steps::train::train_local(a)),
        Command::ExportWeights(a) => step(fil_steps::export::run(&fil_steps::export::ExportArgs {
            no_verify: cli.no_verify,
            ..a.clone()
        })),
        Command::FuseLabel(a) => step(fil_steps::fuse::run(a)),
        Command::TrainGuide(a) => step(fil_steps::train::train_guide(a)),
        Command::Transfer(a) => step(fil_steps::train::transfer(a)),
        Command::Cloud(a) => cmd::cloud::run(a),
        Command::Robot(a) => step(fil_steps::robot::run(a)),
        Command::Evaluate(a) => cmd::evaluate::run(a),
        Command::Report(a) => cmd::report::run(a),
        Command::Inspect(a) => cmd::inspect::run(a),
        Command::Preview(a) => cmd::preview::run(a),
        Command::Run(a) => pipeline::run(a),
        Command::Bench(a) => cmd::bench::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
