//! The crate's error type.

/// Everything that can go wrong in the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A value could not be parsed; `choices` lists what is accepted.
    #[error("invalid {what} '{value}': expected {choices}")]
    Parse {
        /// What was being parsed ("style", "weather", ...).
        what: &'static str,
        /// The offending text.
        value: String,
        /// The accepted forms.
        choices: String,
    },
    /// A camera size below the 32x64 minimum (or absurdly large).
    #[error("camera size {height}x{width} is not supported: need height >= 32, width >= 64, at most 4096 each")]
    CameraSize {
        /// Requested height in pixels.
        height: u32,
        /// Requested width in pixels.
        width: u32,
    },
    /// A configuration value outside its range.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// The world generator could not build a valid route for this spec.
    #[error("cannot generate a {style} world from seed {seed}: {reason}")]
    Generation {
        /// Style name.
        style: String,
        /// Seed.
        seed: u64,
        /// Why.
        reason: String,
    },
    /// The caller's callback or driver asked to stop (its own error is kept by the caller).
    #[error("aborted: {0}")]
    Aborted(String),
}
