//! Steering policies for Federated Imitation Learning, on candle (CPU).
//!
//! - [`spec`]: network families (PilotNet, VGG-like) and the feature/decision split.
//! - [`preprocess`]: per-sensor input encoding shared by training and inference.
//! - [`policy`]: parameters, seeded init, forward pass, inference, save/load.
//! - [`balance`]: per-sample loss weights by challenge kind and steering band.
//! - [`train`]: behavioural cloning, guide training on fused labels, layer transfer.
//! - `backprop`: the hand-written forward and backward passes that training and inference run.
//! - [`adam`]: the optimizer (Adam with the L2 term folded in, one pass per tensor).
//! - [`fusion`]: the cloud's pseudo-label rules (median, mean, trimmed mean, weighted) and the
//!   methods beyond one scene (domain-weighted median, abstention, CRH truth discovery, calibrated).
//! - [`domain`]: a robot's training domain in its network's feature space, and a scene's distance from it.
//! - [`bench`]: throughput measurements for `fil bench train`.
//! - [`layers`]: the layers on candle tensors (fil-kernels convolutions under candle autograd); they
//!   build `Policy::forward`, the test reference the `backprop` passes are checked against. Training
//!   and inference run `backprop`, which calls fil-kernels' slice kernels directly.

pub mod adam;
mod backprop;
pub mod balance;
pub mod bench;
pub mod cluster;
pub mod domain;
pub mod error;
pub mod fusion;
pub mod layers;
mod loader;
pub mod policy;
pub mod preprocess;
pub mod spec;
pub mod synthetic;
pub mod train;
mod view;

pub use balance::{frame_kind, Balance};
pub use bench::{bench, fma_peak_flops, Measure, TrainBench};
pub use cluster::{group_means, kmeans, Clusters, SceneStatistics};
pub use domain::DomainStats;
pub use error::TrainError;
pub use fusion::{
    crh, fuse, simplex_least_squares, spread, weighted_mean, weighted_median, CrhOutcome,
    FusionMethod, FusionRule,
};
pub use loader::CHANNEL_DEPTH;
pub use policy::{
    check_dataset, output_json, predict_dataset, predict_dataset_features, Policy, SceneFeatures,
};
pub use preprocess::{Crop, DepthOptics, Normaliser, SEMANTIC_CLASSES};
pub use spec::{ConvLayer, PolicySpec};
pub use train::{
    train, Freeze, Labels, LrSchedule, NoProgress, Progress, Select, TrainConfig, TrainOutcome,
};
