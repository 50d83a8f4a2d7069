//! The FIL steps as typed functions, shared by the `fil` command line and by services: the
//! knowledge fusion of the robots' models over the cloud's scenes ([`fuse`]), the three training
//! steps ([`train`]: private, guide, transfer), the upload ([`export`]), closed-loop evaluation
//! and its statistics ([`evaluate`], [`stats`]), and the online loop of the paper's Algorithm 1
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
pub mod progress;
pub mod replay;
pub mod robot;
pub mod sensors;
pub mod stats;
pub mod traffic;
pub mod train;
pub mod units;

pub use error::{Context, Result, StepError};

/// The version of fil written into uploads, acks and generation manifests.
pub const FIL_VERSION: &str = env!("CARGO_PKG_VERSION");
