//! One module per subcommand: each holds its clap arguments and a `run` function (`generation`
//! holds the steps `cloud serve` and `cloud replay` share).

pub mod bench;
pub mod bench_memory;
pub mod cloud;
pub mod evaluate;
pub mod export;
pub mod fuse;
pub mod generation;
pub mod inspect;
pub mod preview;
pub mod record;
pub mod render;
pub mod replay;
pub mod report;
pub mod robot;
pub mod train;
