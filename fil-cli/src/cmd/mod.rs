//! One module per subcommand that is more than a step of `fil-steps` (those the binary calls
//! directly): each holds its clap arguments and a `run` function.

pub mod bench;
pub mod cloud;
pub mod evaluate;
pub mod import;
pub mod inspect;
pub mod onnx;
pub mod preview;
pub mod record;
pub mod render;
pub mod report;
