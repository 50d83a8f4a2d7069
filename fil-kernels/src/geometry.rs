//! Shapes of one 2-D convolution and their validation.

use crate::error::KernelError;

/// Sizes of a square-kernel 2-D convolution over an NCHW batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvGeometry {
    /// Batch size.
    pub n: usize,
    /// Input channels.
    pub c: usize,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Output channels.
    pub o: usize,
    /// Kernel size (k x k).
    pub k: usize,
    /// Stride (both dimensions).
    pub stride: usize,
    /// Zero padding (both dimensions, both sides).
    pub padding: usize,
    /// Output height.
    pub oh: usize,
    /// Output width.
    pub ow: usize,
}

impl ConvGeometry {
    /// Geometry from an input shape `[n, c, h, w]` and weight shape `[o, c, k, k]`.
    pub fn new(
        x: &[usize],
        wt: &[usize],
        stride: usize,
        padding: usize,
    ) -> Result<Self, KernelError> {
        let &[n, c, h, w] = x else {
            return Err(KernelError::Rank {
                what: "input",
                expected: 4,
                got: x.to_vec(),
            });
        };
        let &[o, wc, kh, kw] = wt else {
            return Err(KernelError::Rank {
                what: "weight",
                expected: 4,
                got: wt.to_vec(),
            });
        };
        if wc != c {
            return Err(KernelError::Channels {
                input: c,
                weight: wc,
            });
        }
        if kh != kw {
            return Err(KernelError::KernelNotSquare { kh, kw });
        }
        if stride == 0 {
            return Err(KernelError::ZeroStride);
        }
        let k = kh;
        let too_small = KernelError::TooSmall { h, w, padding, k };
        if n == 0 || c == 0 || o == 0 || k == 0 || h + 2 * padding < k || w + 2 * padding < k {
            return Err(too_small);
        }
        let oh = (h + 2 * padding - k) / stride + 1;
        let ow = (w + 2 * padding - k) / stride + 1;
        Ok(Self {
            n,
            c,
            h,
            w,
            o,
            k,
            stride,
            padding,
            oh,
            ow,
        })
    }

    /// Rows of the lowered (patch) matrix: `c * k * k`.
    pub fn ckk(&self) -> usize {
        self.c * self.k * self.k
    }

    /// Output pixels per image: `oh * ow`.
    pub fn ohw(&self) -> usize {
        self.oh * self.ow
    }

    /// Input pixels per image and channel: `h * w`.
    pub fn hw(&self) -> usize {
        self.h * self.w
    }

    /// Multiply-adds of the forward pass for the whole batch.
    pub fn macs(&self) -> usize {
        self.n * self.o * self.ckk() * self.ohw()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_size_of_the_candle_bug_shape() {
        let g = ConvGeometry::new(&[32, 3, 66, 200], &[24, 3, 5, 5], 2, 0).unwrap();
        assert_eq!((g.oh, g.ow), (31, 98));
        assert_eq!(g.ckk(), 75);
    }

    #[test]
    fn rejects_bad_shapes() {
        assert!(matches!(
            ConvGeometry::new(&[1, 3, 4, 4], &[2, 4, 3, 3], 1, 0),
            Err(KernelError::Channels { .. })
        ));
        assert!(matches!(
            ConvGeometry::new(&[1, 3, 2, 2], &[2, 3, 3, 3], 1, 0),
            Err(KernelError::TooSmall { .. })
        ));
        assert!(matches!(
            ConvGeometry::new(&[1, 3, 4, 4], &[2, 3, 3, 2], 1, 0),
            Err(KernelError::KernelNotSquare { .. })
        ));
        assert!(ConvGeometry::new(&[1, 3, 4, 4], &[2, 3, 3, 3], 0, 0).is_err());
        assert!(ConvGeometry::new(&[3, 4, 4], &[2, 3, 3, 3], 1, 0).is_err());
    }
}
