//! The network's primitive layers on candle tensors (differentiable with candle's autograd), on the
//! `fil-kernels` convolutions (fused bias and ELU, a backward pass for every size, stride and
//! padding). Training and inference run the hand-written passes of `backprop` on the same kernels;
//! these layers build `Policy::forward`, the autograd reference those passes are tested against.

use candle_core::{Result, Tensor};

/// ELU's alpha (PyTorch's default).
pub const ELU_ALPHA: f64 = 1.0;

/// 2-D convolution plus bias: `x [N, Cin, H, W]`, `w [Cout, Cin, k, k]`, `b [Cout]`, same stride and
/// zero padding on both axes, no dilation or groups. Returns the pre-activation `[N, Cout, H', W']`.
///
/// Differentiable for every size, stride and padding (no candle 0.11 shape bug); the input gradient
/// is only computed when `x` is tracked (never for the network input).
pub fn conv2d(x: &Tensor, w: &Tensor, b: &Tensor, stride: usize, pad: usize) -> Result<Tensor> {
    fil_kernels::conv2d(x, w, Some(b), stride, pad)
}

/// [`conv2d`] followed by [`elu`], fused into the convolution's epilogue.
pub fn conv2d_elu(x: &Tensor, w: &Tensor, b: &Tensor, stride: usize, pad: usize) -> Result<Tensor> {
    fil_kernels::conv2d_elu(x, w, Some(b), stride, pad)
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
    fn fused_elu_matches_unfused() {
        let dev = Device::Cpu;
        let x = Tensor::arange(0f32, 50.0, &dev)
            .unwrap()
            .reshape((1, 2, 5, 5))
            .unwrap();
        let x = ((x / 10.0).unwrap() - 2.0).unwrap();
        let w = Tensor::arange(0f32, 18.0, &dev)
            .unwrap()
            .reshape((1, 2, 3, 3))
            .unwrap();
        let w = ((w / 20.0).unwrap() - 0.4).unwrap();
        let b = Tensor::new(&[-0.3f32], &dev).unwrap();
        let a = conv2d_elu(&x, &w, &b, 2, 1)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let r = elu(&conv2d(&x, &w, &b, 2, 1).unwrap())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        for (p, q) in a.iter().zip(&r) {
            assert!((p - q).abs() < 1e-5, "{p} vs {q}");
        }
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
