//! Lowering between one image `[c, h, w]` and its patch matrix `[c*k*k, pixels]` (im2col / col2im).
//!
//! Row `r = (ci*k + ki)*k + kj` of the patch matrix holds, for each output pixel `p = oh*ow_count + ow`
//! of the chosen pixel range, the input value under kernel tap `(ki, kj)` of channel `ci`
//! (zero where that tap falls on the padding).

use crate::geometry::ConvGeometry;

/// Calls `f(row, dst_offset, ih, ow_lo, ow_hi, len)` for every run of one output row inside the
/// pixel range `p0..p1`, for kernel row `ki`.
#[inline(always)]
fn for_each_run(
    g: &ConvGeometry,
    ki: usize,
    p0: usize,
    p1: usize,
    mut f: impl FnMut(usize, Option<usize>, usize, usize),
) {
    let mut p = p0;
    while p < p1 {
        let oh = p / g.ow;
        let ow0 = p % g.ow;
        let ow1 = g.ow.min(ow0 + (p1 - p));
        let ih = (oh * g.stride + ki) as isize - g.padding as isize;
        let ih = (ih >= 0 && (ih as usize) < g.h).then_some(ih as usize);
        f(p - p0, ih, ow0, ow1);
        p += ow1 - ow0;
    }
}

/// `dst[j] = src[j * s]` for every `j`; `src` holds exactly `(dst.len() - 1) * s + 1` values.
/// Written per stride so the loops carry no iterator state and vectorise.
#[inline(always)]
fn gather(dst: &mut [f32], src: &[f32], s: usize) {
    let n = dst.len();
    match s {
        1 => dst.copy_from_slice(&src[..n]),
        2 => {
            let (head, last) = dst.split_at_mut(n - 1);
            for (d, pair) in head.iter_mut().zip(src.chunks_exact(2)) {
                *d = pair[0];
            }
            last[0] = src[2 * (n - 1)];
        }
        _ => {
            for (j, d) in dst.iter_mut().enumerate() {
                *d = src[j * s];
            }
        }
    }
}

thread_local! {
    static PHASES: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Fills `col` (`[c*k*k, p1-p0]`, row-major) with the patches of image `x` (`[c, h, w]`) for the
/// output pixels `p0..p1`.
pub fn im2col(g: &ConvGeometry, x: &[f32], p0: usize, p1: usize, col: &mut [f32]) {
    if g.stride != 2 {
        return im2col_with(g, x, p0, p1, col, None);
    }
    // Stride 2: split every input row into its even and odd columns once, so each patch row is a
    // contiguous copy from one of them instead of a strided gather (each input value is read
    // about k*k/4 times).
    PHASES.with(|cell| match cell.try_borrow_mut() {
        Ok(mut buf) => {
            // Only the input rows the output pixels p0..p1 read.
            let (oh0, oh1) = (p0 / g.ow, (p1.max(p0 + 1) - 1) / g.ow);
            let r0 = (oh0 * 2).saturating_sub(g.padding).min(g.h);
            let r1 = (oh1 * 2 + g.k).saturating_sub(g.padding).min(g.h);
            deinterleave(g, x, r0, r1, &mut buf);
            im2col_with(g, x, p0, p1, col, Some(&buf));
        }
        Err(_) => im2col_with(g, x, p0, p1, col, None),
    })
}

/// Rows `r0..r1` of every channel of the image `x`, each as `[even columns | odd columns]`, into
/// `out` (resized to c*h*w; the other rows are left as they were).
fn deinterleave(g: &ConvGeometry, x: &[f32], r0: usize, r1: usize, out: &mut Vec<f32>) {
    let (w, half) = (g.w, g.w.div_ceil(2));
    out.resize(g.c * g.hw(), 0.0);
    for ci in 0..g.c {
        let span = ci * g.hw() + r0 * w..ci * g.hw() + r1 * w;
        for (src, dst) in x[span.clone()]
            .chunks_exact(w)
            .zip(out[span].chunks_exact_mut(w))
        {
            let (even, odd) = dst.split_at_mut(half);
            for (e, pair) in even.iter_mut().zip(src.chunks(2)) {
                *e = pair[0];
            }
            for (o, pair) in odd.iter_mut().zip(src.chunks_exact(2)) {
                *o = pair[1];
            }
        }
    }
}

fn im2col_with(
    g: &ConvGeometry,
    x: &[f32],
    p0: usize,
    p1: usize,
    col: &mut [f32],
    phases: Option<&[f32]>,
) {
    let np = p1 - p0;
    let half = g.w.div_ceil(2);
    let (k, s, pad) = (g.k, g.stride, g.padding);
    debug_assert!(col.len() >= g.ckk() * np && x.len() >= g.c * g.hw());
    for ci in 0..g.c {
        let xc = &x[ci * g.hw()..(ci + 1) * g.hw()];
        for ki in 0..k {
            for kj in 0..k {
                let r = (ci * k + ki) * k + kj;
                let row = &mut col[r * np..(r + 1) * np];
                let (lo, hi) = g.valid_cols(kj);
                for_each_run(g, ki, p0, p1, |off, ih, ow0, ow1| {
                    let dst = &mut row[off..off + (ow1 - ow0)];
                    let Some(ih) = ih else {
                        dst.fill(0.0);
                        return;
                    };
                    let xrow = &xc[ih * g.w..(ih + 1) * g.w];
                    let a = lo.clamp(ow0, ow1);
                    let b = hi.clamp(a, ow1);
                    dst[..a - ow0].fill(0.0);
                    dst[b - ow0..].fill(0.0);
                    let mid = &mut dst[a - ow0..b - ow0];
                    if mid.is_empty() {
                        return;
                    }
                    // First input column of the run; `a >= lo` guarantees it is inside the image.
                    let i0 = a * s + kj - pad;
                    match phases {
                        Some(ph) => {
                            // Column i0 + 2j of the row is entry i0/2 + j of its parity's half.
                            let prow = &ph[ci * g.hw() + ih * g.w..ci * g.hw() + (ih + 1) * g.w];
                            let start = (i0 % 2) * half + i0 / 2;
                            mid.copy_from_slice(&prow[start..start + mid.len()]);
                        }
                        None => gather(mid, &xrow[i0..i0 + (mid.len() - 1) * s + 1], s),
                    }
                });
            }
        }
    }
}

/// Adds the patch-matrix gradient `col` (`[c*k*k, oh*ow]`, the whole image) back onto the image
/// gradient `dx` (`[c, h, w]`), which the caller has zeroed or wants accumulated into.
pub fn col2im_add(g: &ConvGeometry, col: &[f32], dx: &mut [f32]) {
    let np = g.ohw();
    let (k, s, pad) = (g.k, g.stride, g.padding);
    debug_assert!(col.len() >= g.ckk() * np && dx.len() >= g.c * g.hw());
    for ci in 0..g.c {
        let xc = &mut dx[ci * g.hw()..(ci + 1) * g.hw()];
        for ki in 0..k {
            for kj in 0..k {
                let r = (ci * k + ki) * k + kj;
                let row = &col[r * np..(r + 1) * np];
                let (lo, hi) = g.valid_cols(kj);
                if lo >= hi {
                    continue;
                }
                for_each_run(g, ki, 0, np, |off, ih, _, _| {
                    let Some(ih) = ih else { return };
                    let xrow = &mut xc[ih * g.w..(ih + 1) * g.w];
                    let src = &row[off + lo..off + hi];
                    let i0 = lo * s + kj - pad;
                    if s == 1 {
                        for (d, v) in xrow[i0..i0 + src.len()].iter_mut().zip(src) {
                            *d += *v;
                        }
                    } else {
                        let dst = &mut xrow[i0..i0 + (src.len() - 1) * s + 1];
                        for (d, v) in dst.iter_mut().step_by(s).zip(src) {
                            *d += *v;
                        }
                    }
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Straightforward patch value, for checking.
    fn tap(g: &ConvGeometry, x: &[f32], r: usize, p: usize) -> f32 {
        let (ci, ki, kj) = (r / (g.k * g.k), (r / g.k) % g.k, r % g.k);
        let (oh, ow) = (p / g.ow, p % g.ow);
        let ih = (oh * g.stride + ki) as isize - g.padding as isize;
        let iw = (ow * g.stride + kj) as isize - g.padding as isize;
        if ih < 0 || iw < 0 || ih >= g.h as isize || iw >= g.w as isize {
            0.0
        } else {
            x[ci * g.hw() + ih as usize * g.w + iw as usize]
        }
    }

    #[test]
    fn im2col_matches_brute_force_on_every_range() {
        for &(h, w, k, s, pad) in &[
            (5, 7, 3, 1, 1),
            (9, 8, 5, 2, 0),
            (6, 11, 5, 2, 2),
            (4, 4, 3, 3, 1),
            (7, 5, 1, 2, 0),
        ] {
            let g = ConvGeometry::new(&[1, 2, h, w], &[1, 2, k, k], s, pad).unwrap();
            let x: Vec<f32> = (0..2 * h * w).map(|i| i as f32 + 1.0).collect();
            let np = g.ohw();
            for (p0, p1) in [(0, np), (1, np), (0, np / 2 + 1), (np / 3, np)] {
                let mut col = vec![f32::NAN; g.ckk() * (p1 - p0)];
                im2col(&g, &x, p0, p1, &mut col);
                for r in 0..g.ckk() {
                    for p in p0..p1 {
                        assert_eq!(
                            col[r * (p1 - p0) + p - p0],
                            tap(&g, &x, r, p),
                            "{g:?} r={r} p={p}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn col2im_is_the_adjoint_of_im2col() {
        // <im2col(x), c> == <x, col2im(c)> for all x, c.
        for &(h, w, k, s, pad) in &[
            (5, 7, 3, 1, 1),
            (9, 8, 5, 2, 0),
            (6, 11, 5, 2, 2),
            (4, 4, 3, 3, 1),
        ] {
            let g = ConvGeometry::new(&[1, 2, h, w], &[1, 2, k, k], s, pad).unwrap();
            let x: Vec<f32> = (0..2 * h * w)
                .map(|i| ((i * 7) % 13) as f32 - 6.0)
                .collect();
            let c: Vec<f32> = (0..g.ckk() * g.ohw())
                .map(|i| ((i * 5) % 11) as f32 - 5.0)
                .collect();
            let mut col = vec![0.0; c.len()];
            im2col(&g, &x, 0, g.ohw(), &mut col);
            let lhs: f32 = col.iter().zip(&c).map(|(a, b)| a * b).sum();
            let mut dx = vec![0.0; x.len()];
            col2im_add(&g, &c, &mut dx);
            let rhs: f32 = dx.iter().zip(&x).map(|(a, b)| a * b).sum();
            assert_eq!(lhs, rhs, "{g:?}");
        }
    }
}
