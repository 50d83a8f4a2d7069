//! The network's primitive layers. Every convolution of every policy goes through [`conv2d`], so the
//! convolution backend can be switched in one place (today: candle's own `Tensor::conv2d`; the
//! `fil-kernels` CPU kernels are meant to replace it here).

use candle_core::{Result, Tensor};

/// ELU's alpha (PyTorch's default).
pub const ELU_ALPHA: f64 = 1.0;

/// 2-D convolution plus bias: `x [N, Cin, H, W]`, `w [Cout, Cin, k, k]`, `b [Cout]`, same stride and
/// zero padding on both axes, no dilation or groups. Returns the pre-activation `[N, Cout, H', W']`.
///
/// Callers keep `(H + 2*pad - k) % stride == 0` on both axes (see [`crate::spec`]), which also keeps
/// candle 0.11's conv2d backward away from its shape bug.
pub fn conv2d(x: &Tensor, w: &Tensor, b: &Tensor, stride: usize, pad: usize) -> Result<Tensor> {
    let y = x.conv2d(w, pad, stride, 1, 1)?;
    y.broadcast_add(&b.reshape((1, b.dim(0)?, 1, 1))?)
}

/// Fully connected layer in `nn.Linear` layout: `x [N, in]`, `w [out, in]`, `b [out]` -> `x w^T + b`.
pub fn linear(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    x.matmul(&w.t()?)?.broadcast_add(b)
}

/// ELU activation with [`ELU_ALPHA`].
pub fn elu(x: &Tensor) -> Result<Tensor> {
    x.elu(ELU_ALPHA)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn conv2d_adds_bias_per_channel() {
        let dev = Device::Cpu;
        let x = Tensor::ones((1, 1, 3, 3), candle_core::DType::F32, &dev).unwrap();
        let w = Tensor::ones((2, 1, 3, 3), candle_core::DType::F32, &dev).unwrap();
        let b = Tensor::new(&[0.5f32, -1.0], &dev).unwrap();
        let y = conv2d(&x, &w, &b, 1, 0).unwrap();
        assert_eq!(
            y.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            vec![9.5, 8.0]
        );
        let y = conv2d(&x, &w, &b, 2, 1).unwrap();
        assert_eq!(y.dims(), &[1, 2, 2, 2]);
    }

    #[test]
    fn linear_matches_torch_layout() {
        let dev = Device::Cpu;
        let x = Tensor::new(&[[1.0f32, 2.0]], &dev).unwrap();
        let w = Tensor::new(&[[1.0f32, 0.0], [0.0, 1.0], [1.0, 1.0]], &dev).unwrap();
        let b = Tensor::new(&[0.0f32, 1.0, 2.0], &dev).unwrap();
        let y = linear(&x, &w, &b).unwrap();
        assert_eq!(y.to_vec2::<f32>().unwrap(), vec![vec![1.0, 3.0, 5.0]]);
    }
}
