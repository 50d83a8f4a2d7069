//! Typed errors for the kernels; they travel through candle as `candle_core::Error::Wrapped`.

/// Why a kernel refused its arguments.
#[derive(Debug, thiserror::Error, Clone, PartialEq, Eq)]
pub enum KernelError {
    /// A tensor has the wrong number of dimensions.
    #[error("conv2d: {what} must have rank {expected}, got shape {got:?}")]
    Rank {
        /// Which argument.
        what: &'static str,
        /// The rank it needs.
        expected: usize,
        /// The shape it had.
        got: Vec<usize>,
    },
    /// The weight's input channels differ from the input's channels.
    #[error("conv2d: input has {input} channels but the weight expects {weight}")]
    Channels {
        /// Channels of the input.
        input: usize,
        /// Input channels of the weight.
        weight: usize,
    },
    /// The kernel is not square.
    #[error("conv2d: kernel must be square, got {kh}x{kw}")]
    KernelNotSquare {
        /// Kernel height.
        kh: usize,
        /// Kernel width.
        kw: usize,
    },
    /// The bias does not have one value per output channel.
    #[error("conv2d: bias must have shape [{out}], got {got:?}")]
    Bias {
        /// Output channels.
        out: usize,
        /// The bias shape.
        got: Vec<usize>,
    },
    /// Stride zero.
    #[error("conv2d: stride must be at least 1")]
    ZeroStride,
    /// The (padded) input is smaller than the kernel, or some dimension is zero.
    #[error("conv2d: input {h}x{w} with padding {padding} is too small for kernel {k} (or a size is zero)")]
    TooSmall {
        /// Input height.
        h: usize,
        /// Input width.
        w: usize,
        /// Padding.
        padding: usize,
        /// Kernel size.
        k: usize,
    },
    /// Only f32 tensors are supported.
    #[error("conv2d: only f32 is supported, got {0}")]
    DType(String),
    /// Only CPU tensors are supported.
    #[error("conv2d: only CPU tensors are supported")]
    Device,
    /// A tensor's storage is not contiguous where the kernel needs it to be.
    #[error("conv2d: {0} is not contiguous")]
    NotContiguous(&'static str),
    /// A benchmark was asked for a shape the network cannot take.
    #[error("bench: {0}")]
    Bench(String),
}

impl From<KernelError> for candle_core::Error {
    fn from(e: KernelError) -> Self {
        candle_core::Error::wrap(e)
    }
}
