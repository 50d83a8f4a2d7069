//! Fully connected layers in `nn.Linear` layout (`w [out, in]`), forward and backward.
//!
//! The policies' dense layers have few rows per call (a shard of a batch) and a wide first
//! layer, so a general GEMM spends most of its time packing the weights. These loops read the
//! weights in place instead, in register blocks: the forward pass as 4 x 4 blocks of dot
//! products (16-lane partial sums), the gradients as 4 rows x 64 columns of linear
//! combinations. Each loop is compiled per vector level (`simd::dispatch`) from one source, and
//! every sum runs in a fixed order, so results do not depend on the CPU's level.

use crate::kernel::Grads;
use crate::simd::dispatch;

/// Lanes of the forward's partial sums.
const V: usize = 16;
/// Rows (and weight rows) per forward block.
const B: usize = 4;
/// Columns per block of the linear combinations.
const W: usize = 64;

/// `y[i, j] = b[j] + x[i, :] . w[j, :]` (`x [n, inp]`, `w [out, inp]`, `y [n, out]`).
#[inline(always)]
fn dots_generic(x: &[f32], w: &[f32], b: &[f32], dims: (usize, usize, usize), y: &mut [f32]) {
    let (n, inp, out) = dims;
    if n == 0 || out == 0 {
        return;
    }
    let kv = inp / V * V;
    for i0 in (0..n).step_by(B) {
        // Rows past the end repeat the last one; their sums are not stored.
        let xs: [&[f32]; B] = std::array::from_fn(|a| &x[(i0 + a).min(n - 1) * inp..][..inp]);
        for j0 in (0..out).step_by(B) {
            let ws: [&[f32]; B] = std::array::from_fn(|c| &w[(j0 + c).min(out - 1) * inp..][..inp]);
            let mut acc = [[[0.0f32; V]; B]; B];
            for k in (0..kv).step_by(V) {
                let xv: [&[f32]; B] = std::array::from_fn(|a| &xs[a][k..k + V]);
                let wv: [&[f32]; B] = std::array::from_fn(|c| &ws[c][k..k + V]);
                for a in 0..B {
                    for c in 0..B {
                        for l in 0..V {
                            acc[a][c][l] += xv[a][l] * wv[c][l];
                        }
                    }
                }
            }
            for a in 0..B.min(n - i0) {
                for c in 0..B.min(out - j0) {
                    let mut s = lanes_sum(&acc[a][c]);
                    for k in kv..inp {
                        s += xs[a][k] * ws[c][k];
                    }
                    y[(i0 + a) * out + j0 + c] = s + b[j0 + c];
                }
            }
        }
    }
}

/// Sum of 16 lanes as a fixed tree.
#[inline(always)]
fn lanes_sum(v: &[f32; V]) -> f32 {
    let mut h = *v;
    let mut width = V / 2;
    while width > 0 {
        for l in 0..width {
            h[l] += h[l + width];
        }
        width /= 2;
    }
    h[0]
}

/// `dst[a, k] = sum_t coef[a * rs + t * cs] * src[t, k]` for `a < m`, `t < terms`
/// (`src [terms, len]`, `dst [m, len]`), the terms added in order.
#[inline(always)]
fn combos_generic(
    coef: &[f32],
    (rs, cs): (usize, usize),
    (m, terms, len): (usize, usize, usize),
    src: &[f32],
    dst: &mut [f32],
) {
    if m == 0 || len == 0 {
        return;
    }
    let kw = len / W * W;
    for a0 in (0..m).step_by(B) {
        let rows = B.min(m - a0);
        // Coefficients of rows past the end repeat the last row; their results are not stored.
        let ci = |a: usize, t: usize| coef[(a0 + a).min(m - 1) * rs + t * cs];
        for k in (0..kw).step_by(W) {
            let mut acc = [[0.0f32; W]; B];
            for t in 0..terms {
                let s = &src[t * len + k..][..W];
                let c: [f32; B] = std::array::from_fn(|a| ci(a, t));
                for a in 0..B {
                    for l in 0..W {
                        acc[a][l] += c[a] * s[l];
                    }
                }
            }
            for (a, row) in acc.iter().enumerate().take(rows) {
                dst[(a0 + a) * len + k..][..W].copy_from_slice(row);
            }
        }
        for k in kw..len {
            for a in 0..rows {
                let mut s = 0.0f32;
                for t in 0..terms {
                    s += ci(a, t) * src[t * len + k];
                }
                dst[(a0 + a) * len + k] = s;
            }
        }
    }
}

dispatch!(
    /// [`dots_generic`] at the CPU's level.
    fn dots_portable(x: &[f32], w: &[f32], b: &[f32], dims: (usize, usize, usize), y: &mut [f32]) => dots_generic
);
dispatch!(
    /// [`combos_generic`] at the CPU's level.
    fn combos_portable(coef: &[f32], strides: (usize, usize), dims: (usize, usize, usize), src: &[f32], dst: &mut [f32]) => combos_generic
);

/// [`dots_generic`]: AVX-512 register blocks where the CPU has them.
fn dots(x: &[f32], w: &[f32], b: &[f32], dims: (usize, usize, usize), y: &mut [f32]) {
    let (n, inp, out) = dims;
    assert!(x.len() >= n * inp && w.len() >= out * inp && b.len() >= out && y.len() >= n * out);
    #[cfg(target_arch = "x86_64")]
    if crate::simd::level() == crate::simd::Level::V4 {
        // SAFETY: AVX-512F is present; the sizes were checked above.
        unsafe { avx512::dots(x, w, b, dims, y) };
        return;
    }
    dots_portable(x, w, b, dims, y)
}

/// [`combos_generic`]: AVX-512 register blocks where the CPU has them.
fn combos(
    coef: &[f32],
    strides: (usize, usize),
    dims: (usize, usize, usize),
    src: &[f32],
    dst: &mut [f32],
) {
    let ((rs, cs), (m, terms, len)) = (strides, dims);
    if m == 0 || len == 0 {
        return;
    }
    assert!(terms == 0 || coef.len() > (m - 1) * rs + (terms - 1) * cs);
    assert!(src.len() >= terms * len && dst.len() >= m * len);
    #[cfg(target_arch = "x86_64")]
    if crate::simd::level() == crate::simd::Level::V4 {
        // SAFETY: AVX-512F is present; the sizes were checked above.
        unsafe { avx512::combos(coef, strides, dims, src, dst) };
        return;
    }
    combos_portable(coef, strides, dims, src, dst)
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{B, V};
    use std::arch::x86_64::*;

    /// Mask of the first `n.min(16)` lanes.
    #[inline(always)]
    fn mask(n: usize) -> __mmask16 {
        if n >= 16 {
            0xffff
        } else {
            ((1u32 << n) - 1) as __mmask16
        }
    }

    /// `dots_generic` in registers: a 4 x 4 block of 16-lane partial sums per pass over `inp`,
    /// the last partial vector masked.
    ///
    /// # Safety
    /// AVX-512F must be present; `x`, `w`, `b` and `y` must hold `[n, inp]`, `[out, inp]`,
    /// `[out]` and `[n, out]`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn dots(
        x: &[f32],
        w: &[f32],
        b: &[f32],
        (n, inp, out): (usize, usize, usize),
        y: &mut [f32],
    ) {
        if n == 0 || out == 0 {
            return;
        }
        let (xp, wp) = (x.as_ptr(), w.as_ptr());
        // Weight rows outer: each block of them is read once, while the (fewer) input rows stay
        // in cache.
        for j0 in (0..out).step_by(B) {
            let ws: [*const f32; B] = std::array::from_fn(|c| wp.add((j0 + c).min(out - 1) * inp));
            for i0 in (0..n).step_by(B) {
                let xs: [*const f32; B] =
                    std::array::from_fn(|a| xp.add((i0 + a).min(n - 1) * inp));
                let mut acc = [[_mm512_setzero_ps(); B]; B];
                let mut k = 0;
                while k < inp {
                    let m = mask(inp - k);
                    let xv: [__m512; B] =
                        std::array::from_fn(|a| _mm512_maskz_loadu_ps(m, xs[a].add(k)));
                    let wv: [__m512; B] =
                        std::array::from_fn(|c| _mm512_maskz_loadu_ps(m, ws[c].add(k)));
                    for a in 0..B {
                        for c in 0..B {
                            acc[a][c] = _mm512_fmadd_ps(xv[a], wv[c], acc[a][c]);
                        }
                    }
                    k += V;
                }
                for a in 0..B.min(n - i0) {
                    for c in 0..B.min(out - j0) {
                        y[(i0 + a) * out + j0 + c] = _mm512_reduce_add_ps(acc[a][c]) + b[j0 + c];
                    }
                }
            }
        }
    }

    /// `combos_generic` in registers: 4 rows x 64 columns per pass over the terms, the last
    /// partial columns masked.
    ///
    /// # Safety
    /// AVX-512F must be present; the slices must hold what `combos_generic` reads and writes.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn combos(
        coef: &[f32],
        (rs, cs): (usize, usize),
        (m, terms, len): (usize, usize, usize),
        src: &[f32],
        dst: &mut [f32],
    ) {
        const VS: usize = 4;
        let (sp, dp, cp) = (src.as_ptr(), dst.as_mut_ptr(), coef.as_ptr());
        // Column blocks outer: the terms' slice of one block stays in cache for every row block.
        let mut k = 0;
        while k < len {
            let masks: [__mmask16; VS] =
                std::array::from_fn(|v| mask(len.saturating_sub(k + v * V)));
            for a0 in (0..m).step_by(B) {
                let rows = B.min(m - a0);
                let cr: [*const f32; B] = std::array::from_fn(|a| cp.add((a0 + a).min(m - 1) * rs));
                let mut acc = [[_mm512_setzero_ps(); VS]; B];
                for t in 0..terms {
                    // Vectors past `len` are fully masked (no access); wrapping_add, as their
                    // addresses may lie past the slice.
                    let s = sp.add(t * len + k);
                    let sv: [__m512; VS] = std::array::from_fn(|v| {
                        _mm512_maskz_loadu_ps(masks[v], s.wrapping_add(v * V))
                    });
                    for a in 0..B {
                        let c = _mm512_set1_ps(*cr[a].add(t * cs));
                        for v in 0..VS {
                            acc[a][v] = _mm512_fmadd_ps(c, sv[v], acc[a][v]);
                        }
                    }
                }
                for (a, row) in acc.iter().enumerate().take(rows) {
                    let d = dp.add((a0 + a) * len + k);
                    for v in 0..VS {
                        _mm512_mask_storeu_ps(d.wrapping_add(v * V), masks[v], row[v]);
                    }
                }
            }
            k += VS * V;
        }
    }
}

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
    dots(x, w, b, (n, inp, out), &mut y);
    y
}

/// Gradients of [`linear_forward`] (sizes `(n, in, out)`) from `dy [n, out]`: the input
/// gradient (`[n, in]`) when `need_input`, the weight (`[out, in]`) and bias (`[out]`) gradients
/// when `need_params`.
pub fn linear_backward(
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    (n, inp, out): (usize, usize, usize),
    need_input: bool,
    need_params: bool,
) -> Grads {
    assert!(x.len() >= n * inp && w.len() >= out * inp && dy.len() >= n * out);
    // dx[i, :] = sum_j dy[i, j] w[j, :]
    let dx = need_input.then(|| {
        let mut dx = vec![0.0f32; n * inp];
        combos(dy, (out, 1), (n, out, inp), w, &mut dx);
        dx
    });
    let (dw, db) = if need_params {
        // dw[j, :] = sum_i dy[i, j] x[i, :]
        let mut dw = vec![0.0f32; out * inp];
        combos(dy, (1, out), (out, n, inp), x, &mut dw);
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
    Grads {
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

    #[test]
    fn blocked_loops_match_a_plain_reference_on_odd_sizes() {
        use crate::bench::noise;
        for (n, inp, out) in [
            (1, 1, 1),
            (7, 150, 6),
            (16, 2048, 100),
            (5, 64, 9),
            (3, 17, 4),
        ] {
            let (x, w, b, dy) = (
                noise(n * inp, 1),
                noise(out * inp, 2),
                noise(out, 3),
                noise(n * out, 4),
            );
            let y = linear_forward(&x, &w, &b, n, inp, out);
            let gr = linear_backward(&x, &w, &dy, (n, inp, out), true, true);
            let (dx, dw) = (gr.input.unwrap(), gr.weight.unwrap());
            // The portable loops (what CPUs without AVX-512 run) agree too.
            let mut yp = vec![0.0; n * out];
            dots_portable(&x, &w, &b, (n, inp, out), &mut yp);
            let mut dxp = vec![0.0; n * inp];
            combos_portable(&dy, (out, 1), (n, out, inp), &w, &mut dxp);
            let mut dwp = vec![0.0; out * inp];
            combos_portable(&dy, (1, out), (out, n, inp), &x, &mut dwp);
            for (a, b) in [(&y, &yp), (&dx, &dxp), (&dw, &dwp)] {
                for (u, v) in a.iter().zip(b.iter()) {
                    assert!((u - v).abs() <= 1e-4 * (1.0 + v.abs()), "{u} vs {v}");
                }
            }
            let close = |got: f32, want: f64, what: &str| {
                assert!(
                    (got as f64 - want).abs() <= 1e-4 * (1.0 + want.abs()),
                    "{what} ({n}, {inp}, {out}): {got} vs {want}"
                );
            };
            for i in 0..n {
                for j in 0..out {
                    let want: f64 = (0..inp)
                        .map(|k| x[i * inp + k] as f64 * w[j * inp + k] as f64)
                        .sum::<f64>()
                        + b[j] as f64;
                    close(y[i * out + j], want, "y");
                }
                for k in 0..inp {
                    let want: f64 = (0..out)
                        .map(|j| dy[i * out + j] as f64 * w[j * inp + k] as f64)
                        .sum();
                    close(dx[i * inp + k], want, "dx");
                }
            }
            for j in 0..out {
                for k in 0..inp {
                    let want: f64 = (0..n)
                        .map(|i| dy[i * out + j] as f64 * x[i * inp + k] as f64)
                        .sum();
                    close(dw[j * inp + k], want, "dw");
                }
            }
        }
    }
}
