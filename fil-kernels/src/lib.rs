//! Fast CPU 2-D convolutions for candle 0.11.
//!
//! [`conv2d`] and [`conv2d_elu`] are drop-in, differentiable replacements for candle's `conv2d`
//! on NCHW f32 CPU tensors (square kernels, equal stride and padding in both dimensions). They
//! lower each image with im2col onto the `gemm` crate (AVX-512 kernels where the CPU has them),
//! fuse bias and ELU into the GEMM epilogue, split work over images with rayon, reuse per-thread
//! scratch buffers, and skip the input gradient when the input is not tracked (the network input).
//! Unlike candle 0.11's, the backward pass works for every size, stride and padding.
//!
//! [`bench`] holds a PilotNet-shaped training and inference benchmark.

pub mod bench;
mod conv;
mod error;
pub mod geometry;
mod im2col;
pub mod kernel;
mod matmul;
pub mod simd;

pub use conv::{conv2d, conv2d_act, conv2d_elu};
pub use error::KernelError;
pub use geometry::ConvGeometry;
pub use kernel::Activation;
#[cfg(test)]
mod conv_tests;
