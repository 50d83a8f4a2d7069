//! Fully connected layers in `nn.Linear` layout (`w [out, in]`), forward and backward, on the
//! `gemm` crate (single-threaded: the policies' dense layers are small).

use crate::matmul::{gemm_into, View};

/// `y[n, out] = x[n, in] · w[out, in]^T + b[out]`.
pub fn linear_forward(
    x: &[f32],
    w: &[f32],
    b: &[f32],
    n: usize,
    inp: usize,
    out: usize,
) -> Vec<f32> {
    assert!(x.len() >= n * inp && w.len() >= out * inp && b.len() >= out);
    let mut y = vec![0.0f32; n * out];
    let lhs = View {
        ptr: x.as_ptr(),
        rs: inp as isize,
        cs: 1,
    };
    let rhs = View {
        ptr: w.as_ptr(),
        rs: 1,
        cs: inp as isize,
    };
    // SAFETY: y holds n*out floats; the views address x[n*inp] and w[out*inp].
    unsafe { gemm_into(n, out, inp, y.as_mut_ptr(), out, false, lhs, rhs) };
    for row in y.chunks_exact_mut(out.max(1)) {
        for (v, &bias) in row.iter_mut().zip(b) {
            *v += bias;
        }
    }
    y
}

/// Gradients returned by [`linear_backward`]; `None` where not asked for.
#[derive(Debug, Clone, Default)]
pub struct LinearGrads {
    /// `[n, in]`.
    pub input: Option<Vec<f32>>,
    /// `[out, in]`.
    pub weight: Option<Vec<f32>>,
    /// `[out]`.
    pub bias: Option<Vec<f32>>,
}

/// Gradients of [`linear_forward`] (sizes `(n, in, out)`) from `dy [n, out]`: the input
/// gradient when `need_input`, the weight and bias gradients when `need_params`.
pub fn linear_backward(
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    (n, inp, out): (usize, usize, usize),
    need_input: bool,
    need_params: bool,
) -> LinearGrads {
    assert!(x.len() >= n * inp && w.len() >= out * inp && dy.len() >= n * out);
    let dx = need_input.then(|| {
        let mut dx = vec![0.0f32; n * inp];
        let lhs = View {
            ptr: dy.as_ptr(),
            rs: out as isize,
            cs: 1,
        };
        let rhs = View {
            ptr: w.as_ptr(),
            rs: inp as isize,
            cs: 1,
        };
        // SAFETY: dx holds n*inp floats; the views address dy[n*out] and w[out*inp].
        unsafe { gemm_into(n, inp, out, dx.as_mut_ptr(), inp, false, lhs, rhs) };
        dx
    });
    let (dw, db) = if need_params {
        let mut dw = vec![0.0f32; out * inp];
        let lhs = View {
            ptr: dy.as_ptr(),
            rs: 1,
            cs: out as isize,
        };
        let rhs = View {
            ptr: x.as_ptr(),
            rs: inp as isize,
            cs: 1,
        };
        // SAFETY: dw holds out*inp floats; the views address dy[n*out] and x[n*inp].
        unsafe { gemm_into(out, inp, n, dw.as_mut_ptr(), inp, false, lhs, rhs) };
        let mut db = vec![0.0f32; out];
        for row in dy.chunks_exact(out.max(1)).take(n) {
            for (d, &g) in db.iter_mut().zip(row) {
                *d += g;
            }
        }
        (Some(dw), Some(db))
    } else {
        (None, None)
    };
    LinearGrads {
        input: dx,
        weight: dw,
        bias: db,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forward_and_gradients_by_hand() {
        // x [2, 3], w [2, 3]
        let x = [1.0f32, 2.0, 3.0, -1.0, 0.5, 2.0];
        let w = [0.5f32, -1.0, 2.0, 1.0, 1.0, -0.5];
        let b = [0.1f32, -0.2];
        let y = linear_forward(&x, &w, &b, 2, 3, 2);
        let want = [
            0.5 - 2.0 + 6.0 + 0.1,
            1.0 + 2.0 - 1.5 - 0.2,
            -0.5 - 0.5 + 4.0 + 0.1,
            -1.0 + 0.5 - 1.0 - 0.2,
        ];
        for (a, b) in y.iter().zip(want) {
            assert!((a - b).abs() < 1e-6);
        }
        let dy = [1.0f32, 2.0, -1.0, 0.5];
        let gr = linear_backward(&x, &w, &dy, (2, 3, 2), true, true);
        let (dx, dw, db) = (gr.input.unwrap(), gr.weight.unwrap(), gr.bias.unwrap());
        // dx = dy w
        assert_eq!(dx, vec![2.5, 1.0, 1.0, 0.0, 1.5, -2.25]);
        // dw = dy^T x
        assert_eq!(dw, vec![2.0, 1.5, 1.0, 1.5, 4.25, 7.0]);
        assert_eq!(db, vec![0.0, 2.5]);
        let gr = linear_backward(&x, &w, &dy, (2, 3, 2), false, true);
        assert!(gr.input.is_none() && gr.weight.is_some() && gr.bias.is_some());
    }
}
