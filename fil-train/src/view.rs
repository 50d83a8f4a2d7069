//! Read-only views of the data of f32 CPU tensors, without copying it.

use std::ops::{Deref, Range};

use candle_core::{CpuStorage, Storage, Tensor};

use crate::error::TrainError;

/// A contiguous f32 CPU tensor's data, borrowed (the tensor's storage stays read-locked while the
/// view lives, so nothing may write the tensor meanwhile, `Var::set` included).
pub(crate) struct TensorData<'a> {
    // candle's read guard (its lock type is candle's choice, hence the box).
    guard: Box<dyn Deref<Target = Storage> + Sync + 'a>,
    range: Range<usize>,
}

impl<'a> TensorData<'a> {
    /// The data of `t`; an error unless it is a contiguous f32 CPU tensor.
    pub fn of(t: &'a Tensor) -> Result<Self, TrainError> {
        let (guard, layout) = t.storage_and_layout();
        let range = match (&*guard, layout.contiguous_offsets()) {
            (Storage::Cpu(CpuStorage::F32(_)), Some((a, b))) => a..b,
            _ => {
                return Err(TrainError::Config(
                    "expected a contiguous f32 CPU tensor".into(),
                ))
            }
        };
        Ok(Self {
            guard: Box::new(guard),
            range,
        })
    }

    /// The values.
    pub fn as_slice(&self) -> &[f32] {
        match &**self.guard {
            Storage::Cpu(CpuStorage::F32(v)) => &v[self.range.clone()],
            // `of` admits f32 CPU storage only, and the guard keeps it so.
            _ => &[],
        }
    }
}
