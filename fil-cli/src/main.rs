//! `fil`: the command-line front end of the FIL toolkit.
//!
//! Every subcommand is a thin layer over the library crates (`fil-steps` for the FIL steps, over
//! `fil-formats`, `fil-sim`, `fil-train` and `fil-exchange`): it parses arguments, shows progress
//! and reports errors with their context.
//! Logs go to stderr, data to files or stdout.

mod args;
mod cmd;
mod out;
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
    /// Do not compare the stored hashes of the models, datasets and tables this command reads with
    /// their contents (model_hash, metadata_hash, content_hash), and say so; structure, sizes and
    /// values are still checked. Also lets export-weights export a model that stores no hashes, and
    /// the readers read tables written before tables stored a content_hash.
    #[arg(long, global = true)]
    no_verify: bool,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Drive the expert through a generated world and write an MCAP episode log.
    Record(cmd::record::RecordArgs),
    /// Re-render recorded moments into a Parquet frame dataset (one or several sensors).
    Render(cmd::render::RenderArgs),
    /// Datasets from outside the simulator: `import ros2` turns ROS 2 bags into a frame dataset.
    Import(cmd::import::ImportArgs),
    /// Behavioural cloning on a robot's private data (role `private`).
    TrainLocal(fil_steps::train::TrainLocalArgs),
    /// Keep only the parameters that leave the robot (the upload to the cloud).
    ExportWeights(fil_steps::export::ExportArgs),
    /// Write a policy as an ONNX graph (opset 17) that takes the raw image as the dataset stores it.
    ExportOnnx(cmd::onnx::ExportOnnxArgs),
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
    /// A policy's steering for every frame of a dataset (a Parquet table).
    Predict(fil_steps::predict::PredictArgs),
    /// The paper's tables and figures from a folder of results.
    Report(cmd::report::ReportArgs),
    /// PNG contact sheet of world styles × weathers (RGB | depth | semantic).
    Preview(cmd::preview::PreviewArgs),
    /// Describe any FIL artifact.
    Inspect(cmd::inspect::InspectArgs),
    /// Run a pipeline file make-style, with a content-hash cache.
    Run(pipeline::RunCommand),
    /// The worker side of `fil run --executor ray`: `fil stage exec --store URL --task KEY`.
    #[command(hide = true)]
    Stage(pipeline::StageArgs),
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

/// The error as one line: its message, then each cause that says something new. A cause whose
/// text the line already holds is left out (libraries often repeat their source's message in
/// their own), and a cause that begins with what the line ends with (`inspecting X` and
/// `X: bad footer`) continues the line without saying it twice.
fn error_line(err: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in err.chain() {
        let text = cause.to_string();
        let text = text.trim();
        if text.is_empty() || line.contains(text) {
            continue;
        }
        if line.is_empty() || text.contains(line.as_str()) {
            line = text.to_string();
            continue;
        }
        let rest = continuation(&line, text);
        if !rest.is_empty() && !line.contains(rest) {
            line.push_str(": ");
            line.push_str(rest);
        }
    }
    once_each(&line)
}

/// `line` without a segment (between `": "`) that only repeats the end of the one before it:
/// the steps' contexts carry their whole chain in one message, so `opening X` and `X: bad
/// footer` arrive as one text, `opening X: X: bad footer`.
fn once_each(line: &str) -> String {
    let mut kept: Vec<&str> = Vec::new();
    for seg in line.split(": ") {
        if let Some(prev) = kept.last() {
            let repeats = *prev == seg
                || prev
                    .strip_suffix(seg)
                    .is_some_and(|head| head.ends_with([' ', '(', '`', '\'', '"']));
            if repeats && !seg.trim().is_empty() {
                continue;
            }
        }
        kept.push(seg);
    }
    kept.join(": ")
}

/// What `text` adds to `line`: `text` without its longest leading segments (up to a `": "`)
/// that `line` ends with, on a word boundary.
fn continuation<'a>(line: &str, text: &'a str) -> &'a str {
    let mut rest = text;
    for (at, _) in text.match_indices(": ") {
        let head = &text[..at];
        let Some(before) = line.strip_suffix(head) else {
            continue;
        };
        if before.is_empty() || before.ends_with([' ', ':', '(', '`', '\'', '"']) {
            rest = &text[at + 2..];
        }
    }
    rest
}

fn main() -> std::process::ExitCode {
    // SIGPIPE stays ignored (Rust's default): a closed stdout is handled where stdout is written
    // (`out`), and a socket the server closed is an error the exchange retries.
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
            "--no-verify: not checking the stored hashes of the models, datasets and tables read \
(their structure, sizes and values still are)",
        );
    }
    let result = match &cli.command {
        Command::Record(a) => cmd::record::run(a),
        Command::Render(a) => cmd::render::run(a),
        Command::Import(a) => cmd::import::run(a),
        Command::TrainLocal(a) => step(fil_steps::train::train_local(a)),
        Command::ExportWeights(a) => step(fil_steps::export::run(&fil_steps::export::ExportArgs {
            no_verify: cli.no_verify,
            ..a.clone()
        })),
        Command::ExportOnnx(a) => cmd::onnx::run(a),
        Command::FuseLabel(a) => step(fil_steps::fuse::run(a)),
        Command::TrainGuide(a) => step(fil_steps::train::train_guide(a)),
        Command::Transfer(a) => step(fil_steps::train::transfer(a)),
        Command::Cloud(a) => cmd::cloud::run(a),
        Command::Robot(a) => step(fil_steps::robot::run(a)),
        Command::Evaluate(a) => cmd::evaluate::run(a),
        Command::Predict(a) => step(fil_steps::predict::predict(a).map(|_| ())),
        Command::Report(a) => cmd::report::run(a),
        Command::Inspect(a) => cmd::inspect::run(a),
        Command::Preview(a) => cmd::preview::run(a),
        Command::Run(a) => pipeline::run_command(a),
        Command::Stage(a) => pipeline::stage(a),
        Command::Bench(a) => cmd::bench::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {}", error_line(&err));
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::error_line;

    #[derive(Debug)]
    struct E(&'static str, Option<Box<E>>);

    impl std::fmt::Display for E {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(self.0)
        }
    }

    impl std::error::Error for E {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            self.1.as_deref().map(|e| e as _)
        }
    }

    fn chain(msgs: &[&'static str]) -> anyhow::Error {
        let mut e: Option<Box<E>> = None;
        for m in msgs.iter().rev() {
            e = Some(Box::new(E(m, e)));
        }
        anyhow::Error::new(*e.expect("one message"))
    }

    #[test]
    fn a_chain_that_repeats_its_sources_prints_each_once() {
        let e = chain(&[
            "exchange s3://b/x: list uploads/: Generic S3 error: connect: refused",
            "Generic S3 error: connect: refused",
            "connect: refused",
            "refused",
        ]);
        assert_eq!(
            error_line(&e),
            "exchange s3://b/x: list uploads/: Generic S3 error: connect: refused"
        );
    }

    #[test]
    fn a_cause_naming_what_its_parent_ends_with_continues_the_line() {
        let e = anyhow::Error::new(E("/d/f.parquet: bad footer", None))
            .context("inspecting /d/f.parquet");
        assert_eq!(error_line(&e), "inspecting /d/f.parquet: bad footer");
    }

    #[test]
    fn a_file_named_twice_within_one_message_is_named_once() {
        let e = anyhow::Error::new(E(
            "verifying /d/s.parquet: /d/s.parquet: stored content_hash a but the contents hash to b",
            None,
        ));
        assert_eq!(
            error_line(&e),
            "verifying /d/s.parquet: stored content_hash a but the contents hash to b"
        );
        // A segment that ends like the one before it only in part is kept.
        let e = anyhow::Error::new(E("reading ab.parquet: b.parquet: gone", None));
        assert_eq!(error_line(&e), "reading ab.parquet: b.parquet: gone");
    }

    #[test]
    fn causes_that_say_something_new_are_all_kept() {
        let e = chain(&["reading a.toml", "line 3", "expected `=`"]);
        assert_eq!(error_line(&e), "reading a.toml: line 3: expected `=`");
        // A word that merely ends like the head is no repetition.
        let e = anyhow::Error::new(E("data: missing", None)).context("writing metadata");
        assert_eq!(error_line(&e), "writing metadata: data: missing");
    }
}
