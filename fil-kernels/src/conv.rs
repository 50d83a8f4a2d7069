//! The candle-facing convolution: a `CustomOp3` over (input, weight, bias) with a backward pass.

use crate::error::KernelError;
use crate::geometry::ConvGeometry;
use crate::kernel::{conv2d_backward, conv2d_forward, Activation, Needs};
use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp3, DType, Device, Layout, Shape, Storage, Tensor};

/// `act(conv2d(x, w) + b)` as a candle custom op.
#[derive(Debug, Clone, Copy)]
struct Conv2dOp {
    stride: usize,
    padding: usize,
    act: Activation,
}

/// The f32 data of a contiguous CPU storage.
fn cpu_f32<'a>(
    s: &'a CpuStorage,
    l: &Layout,
    what: &'static str,
) -> Result<&'a [f32], KernelError> {
    let CpuStorage::F32(v) = s else {
        return Err(KernelError::DType(format!("{:?}", s.dtype())));
    };
    let (start, end) = l
        .contiguous_offsets()
        .ok_or(KernelError::NotContiguous(what))?;
    Ok(&v[start..end])
}

/// Runs `f` on the f32 data of a contiguous CPU tensor.
fn with_f32<R>(
    t: &Tensor,
    what: &'static str,
    f: impl FnOnce(&[f32]) -> Result<R, KernelError>,
) -> Result<R, KernelError> {
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        Storage::Cpu(s) => f(cpu_f32(s, layout, what)?),
        _ => Err(KernelError::Device),
    }
}

impl CustomOp3 for Conv2dOp {
    fn name(&self) -> &'static str {
        match self.act {
            Activation::Identity => "fil-conv2d",
            Activation::Elu => "fil-conv2d-elu",
        }
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let g = ConvGeometry::new(l1.dims(), l2.dims(), self.stride, self.padding)?;
        let x = cpu_f32(s1, l1, "input")?;
        let w = cpu_f32(s2, l2, "weight")?;
        let b = cpu_f32(s3, l3, "bias")?;
        let out = conv2d_forward(&g, x, w, Some(b), self.act);
        Ok((CpuStorage::F32(out), Shape::from((g.n, g.o, g.oh, g.ow))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        // candle records the op when any argument is tracked; a gradient is only worth computing
        // for an argument that is itself a variable or depends on one (not the network input).
        let needs = Needs {
            input: x.track_op(),
            weight: w.track_op(),
            bias: b.track_op(),
        };
        let g = ConvGeometry::new(x.dims(), w.dims(), self.stride, self.padding)?;
        let grad_res = grad_res.contiguous()?;
        let grads = with_f32(x, "input", |xs| {
            with_f32(w, "weight", |ws| {
                with_f32(res, "output", |ys| {
                    with_f32(&grad_res, "output gradient", |gys| {
                        Ok(conv2d_backward(&g, xs, ws, ys, gys, self.act, needs))
                    })
                })
            })
        })?;
        let dev = Device::Cpu;
        let wrap = |v: Option<Vec<f32>>, shape: &Shape| -> candle_core::Result<Option<Tensor>> {
            v.map(|v| Tensor::from_vec(v, shape.clone(), &dev))
                .transpose()
        };
        Ok((
            wrap(grads.input, x.shape())?,
            wrap(grads.weight, w.shape())?,
            wrap(grads.bias, b.shape())?,
        ))
    }
}

/// Checks dtypes and devices and makes the arguments contiguous.
fn prepare(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
) -> candle_core::Result<(Tensor, Tensor, Tensor)> {
    for t in [Some(x), Some(w), b].into_iter().flatten() {
        if t.dtype() != DType::F32 {
            return Err(KernelError::DType(format!("{:?}", t.dtype())).into());
        }
        if !t.device().is_cpu() {
            return Err(KernelError::Device.into());
        }
    }
    let &[o, ..] = w.dims() else {
        return Err(KernelError::Rank {
            what: "weight",
            expected: 4,
            got: w.dims().to_vec(),
        }
        .into());
    };
    let b = match b {
        Some(b) if b.dims() != [o] => {
            return Err(KernelError::Bias {
                out: o,
                got: b.dims().to_vec(),
            }
            .into())
        }
        Some(b) => b.contiguous()?,
        // An untracked zero bias: its gradient is never computed.
        None => Tensor::zeros(o, DType::F32, &Device::Cpu)?,
    };
    Ok((x.contiguous()?, w.contiguous()?, b))
}

/// `act(conv2d(x, w) + b)` on NCHW f32 CPU tensors: weight `[out, in, k, k]`, optional bias `[out]`,
/// the same stride and zero padding in both dimensions. Differentiable; correct for every size,
/// stride and padding.
pub fn conv2d_act(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    stride: usize,
    padding: usize,
    act: Activation,
) -> candle_core::Result<Tensor> {
    let (x, w, b) = prepare(x, w, b)?;
    // Validate here too, so shape errors surface before candle touches the storages.
    ConvGeometry::new(x.dims(), w.dims(), stride, padding)?;
    x.apply_op3(
        &w,
        &b,
        Conv2dOp {
            stride,
            padding,
            act,
        },
    )
}

/// conv2d on NCHW f32 CPU tensors with weight `[out, in, k, k]`, optional bias `[out]`, stride,
/// padding; differentiable (the input gradient is skipped when the input is not tracked, e.g. the
/// network input), correct for every size/stride/padding.
pub fn conv2d(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    stride: usize,
    padding: usize,
) -> candle_core::Result<Tensor> {
    conv2d_act(x, w, b, stride, padding, Activation::Identity)
}

/// [`conv2d`] followed by ELU (alpha = 1), fused into the same pass forward and backward.
pub fn conv2d_elu(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    stride: usize,
    padding: usize,
) -> candle_core::Result<Tensor> {
    conv2d_act(x, w, b, stride, padding, Activation::Elu)
}
