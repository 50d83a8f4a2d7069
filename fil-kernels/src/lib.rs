//! Fast CPU 2-D convolutions for candle 0.11.
//!
//! [`conv2d`] and [`conv2d_elu`] are drop-in, differentiable replacements for candle's `conv2d`
//! on NCHW f32 CPU tensors (square kernels, equal stride and padding in both dimensions). Each
//! image is split once into its zero-padded stride phases (`lowering`), in which every patch row
//! is a contiguous slice. On CPUs with AVX-512 the products run as implicit GEMMs straight from
//! those planes (`direct`: no patch matrix, bias and ELU fused in the epilogue, the input gradient
//! added straight onto the planes); elsewhere patch matrices are copied out and multiplied by the
//! `gemm` crate. Work is split over images with rayon, scratch buffers are reused per thread, and
//! the input gradient is skipped when the input is not tracked (the network input). Unlike candle
//! 0.11's, the backward pass works for every size, stride and padding.
//!
//! [`dense`] holds the fully connected layers' forward and backward passes; [`gather`] the
//! convolution over a one-hot (class-index) image, which picks weights by class instead of
//! multiplying by the one-hot tensor.
//!
//! [`team`] runs short, frequent parallel regions on threads that spin between them.
//!
//! [`bench`] holds a PilotNet-shaped training and inference benchmark; [`peak`] measures the
//! machine's fused multiply-add peak, which no kernel can beat.

pub mod bench;
mod conv;
pub mod dense;
mod direct;
mod error;
pub mod gather;
pub mod geometry;
pub mod kernel;
mod lowering;
mod matmul;
pub mod peak;
pub mod simd;
pub mod team;

pub use conv::{conv2d, conv2d_act, conv2d_elu};
pub use error::KernelError;
pub use geometry::ConvGeometry;
pub use kernel::Activation;
#[cfg(test)]
mod conv_tests;
