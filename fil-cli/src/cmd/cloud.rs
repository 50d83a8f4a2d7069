//! `fil cloud`: the cloud of online FIL on an exchange (`serve`) and the check of a published
//! generation (`replay`), both steps of [`fil_steps`].

use anyhow::Result;
use clap::{Args, Subcommand};
use fil_steps::cloud::ServeArgs;
use fil_steps::replay::ReplayArgs;

/// Arguments of `fil cloud`.
#[derive(Args, Debug)]
pub struct CloudArgs {
    /// What the cloud does.
    #[command(subcommand)]
    pub command: CloudCommand,
}

/// Subcommands of `fil cloud`.
#[derive(Subcommand, Debug)]
pub enum CloudCommand {
    /// Review and ack the robots' uploads, fuse them, train and publish a guide per sensor.
    Serve(Box<ServeArgs>),
    /// Rebuild a published generation's guide from its manifest and check it is identical.
    Replay(ReplayArgs),
}

/// Runs `fil cloud`.
pub fn run(a: &CloudArgs) -> Result<()> {
    match &a.command {
        CloudCommand::Serve(s) => Ok(fil_steps::cloud::serve(s)?),
        CloudCommand::Replay(r) => Ok(fil_steps::replay::run(r)?),
    }
}
