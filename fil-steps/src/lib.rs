//! The FIL steps as typed functions, shared by the `fil` command line and by services: recording
//! and rendering ([`record`], [`render`]), the knowledge fusion of the robots' models over the
//! cloud's scenes ([`fuse`]), the three training steps ([`train`]: private, guide, transfer), the
//! upload ([`export`]), closed-loop evaluation, offline metrics, predictions and their statistics
//! ([`evaluate`], [`offline`], [`predict`], [`stats`]), the paper's tables ([`report`]), and the
//! online loop of the paper's Algorithm 1
//! over an exchange ([`cloud`] with [`generation`] and [`replay`], [`robot`], the traffic they book
//! in [`traffic`]).
//!
//! Each step takes its inputs as one struct (a clap `Args`, so the CLI parses exactly these
//! types) and reads and writes the artifacts of `fil-formats`. Errors are [`StepError`]s with the
//! context of every caller; what the steps report goes to the [`progress`] observer the front
//! end installs.
//!
//! Depends on fil-formats, fil-sim, fil-train and fil-exchange; never on fil-cli.

pub mod cloud;
pub mod driver;
pub mod error;
pub mod evaluate;
pub mod export;
pub mod fuse;
pub mod generation;
mod guide;
pub mod offline;
pub mod predict;
pub mod progress;
pub mod record;
pub mod render;
pub mod replay;
pub mod report;
pub mod robot;
pub mod sensors;
pub mod stats;
pub mod traffic;
pub mod train;
pub mod units;

pub use error::{Context, Result, StepError};

/// The version of fil written into uploads, acks and generation manifests.
pub const FIL_VERSION: &str = env!("CARGO_PKG_VERSION");

/// A step's input struct from command-line words (`argv[0]` names the step), with every option
/// not given at its default: how a service or a test builds a step's input without restating
/// the defaults, e.g. `parse_args::<robot::RobotArgs>(["robot", "--exchange", url, ...])`.
pub fn parse_args<A, I, T>(argv: I) -> Result<A>
where
    A: clap::Args + clap::FromArgMatches,
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let cmd = A::augment_args(clap::Command::new("fil-step").no_binary_name(false));
    let matches = cmd
        .try_get_matches_from(argv)
        .map_err(|e| StepError::msg(e.to_string().trim_end()))?;
    A::from_arg_matches(&matches).map_err(|e| StepError::msg(e.to_string().trim_end()))
}

#[cfg(test)]
mod tests {
    #[test]
    fn parse_args_fills_defaults_and_refuses_unknown_options() {
        let a: crate::train::TrainOpts = super::parse_args(["train", "--epochs", "3"]).unwrap();
        assert_eq!((a.epochs, a.batch_size, a.seed), (3, 32, 0));
        let e = super::parse_args::<crate::train::TrainOpts, _, _>(["train", "--nope"]);
        assert!(e.unwrap_err().to_string().contains("--nope"));
    }
}
