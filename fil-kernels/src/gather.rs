//! Convolution over a one-hot image given by its class indices (semantic segmentation input).
//!
//! A one-hot image of `c` classes has, at each pixel, one channel at 1.0 (the pixel's class) and
//! the rest at 0.0, so a convolution over it is, per output pixel, a sum of the weight columns
//! picked by the classes under the kernel: `y[o, p] = b[o] + sum_(ky, kx) w[o, class(p, ky, kx),
//! ky, kx]`. The passes here index the weights by class instead of multiplying by the one-hot
//! tensor, which is never built: `k * k * o` additions per output pixel instead of
//! `c * k * k * o` multiply-adds (29 times fewer for CARLA's 29 tags), and the weight gradient is
//! a scatter-add of the output gradient. The input is one `f32` class index per pixel (`[n, h, w]`):
//! an index outside `0..c` (a negative one, say) stands for an all-zero pixel, as does the zero
//! padding. No input gradient exists (the input is discrete).
//!
//! Results agree with [`crate::kernel::conv2d_forward`] on the one-hot tensor to rounding (the
//! sums run in another order); they do not depend on the thread count.

use rayon::prelude::*;

use crate::kernel::{threads, Activation};
use crate::simd::dispatch;
use crate::{simd, ConvGeometry};

/// Output channels are handled in blocks of this many lanes (zero-padded), so every inner loop
/// has a fixed length the compiler turns into whole vector instructions.
const LANES: usize = 16;

/// Output channels rounded up to whole [`LANES`] blocks.
fn padded(o: usize) -> usize {
    o.div_ceil(LANES) * LANES
}

/// `w` (`[o, c, k, k]`) re-laid as `[c, k, k, padded(o)]`: one contiguous, zero-padded output
/// vector per tap.
fn taps_major(g: &ConvGeometry, w: &[f32]) -> Vec<f32> {
    let (taps, op) = (g.ckk(), padded(g.o));
    let mut t = vec![0.0; taps * op];
    for o in 0..g.o {
        for j in 0..taps {
            t[j * op + o] = w[o * taps + j];
        }
    }
    t
}

/// Marks a pixel of [`offsets`] whose class is outside `0..c` (or the zero padding).
const NONE: u32 = u32::MAX;

/// One image's class indices as row offsets into the tap-major weights (`class * k * k`, or
/// [`NONE`]), zero-padded by `g.padding` on every side: `[h + 2p, w + 2p]`, so every kernel tap
/// of every output pixel lands inside it.
fn offsets(g: &ConvGeometry, src: &[f32]) -> Vec<u32> {
    let (p, pw) = (g.padding, g.w + 2 * g.padding);
    let mut out = vec![NONE; (g.h + 2 * p) * pw];
    for (y, row) in src.chunks_exact(g.w).enumerate() {
        for (d, &t) in out[(y + p) * pw + p..][..g.w].iter_mut().zip(row) {
            if t >= 0.0 && t < g.c as f32 {
                *d = (t as usize * g.k * g.k) as u32;
            }
        }
    }
    out
}

/// Output row `oy` of one image (its [`offsets`] `po`) into `dst` (`[ow, padded(o)]`,
/// pixel-major): per pixel and block of [`LANES`] channels, the sum of the weight rows its taps
/// pick (one pass over the taps per block measured faster than all blocks in one pass).
#[inline(always)]
fn forward_row_generic(g: &ConvGeometry, po: &[u32], wt: &[f32], oy: usize, dst: &mut [f32]) {
    let (op, k, pw) = (padded(g.o), g.k, g.w + 2 * g.padding);
    for (ox, px) in dst.chunks_exact_mut(op).enumerate() {
        let base = oy * g.stride * pw + ox * g.stride;
        for (b, out) in px.chunks_exact_mut(LANES).enumerate() {
            let mut acc = [0.0f32; LANES];
            for ky in 0..k {
                let taps = &po[base + ky * pw..][..k];
                for (kx, &off) in taps.iter().enumerate() {
                    if off != NONE {
                        let j = off as usize + ky * k + kx;
                        let row = &wt[j * op + b * LANES..][..LANES];
                        for l in 0..LANES {
                            acc[l] += row[l];
                        }
                    }
                }
            }
            out.copy_from_slice(&acc);
        }
    }
}

dispatch!(
    fn forward_row(g: &ConvGeometry, po: &[u32], wt: &[f32], oy: usize, dst: &mut [f32]) => forward_row_generic
);

/// Scatter-adds output row `oy`'s gradient `dz` (`[ow, padded(o)]`, pixel-major) into the
/// tap-major weight gradient `dwt` at the rows its taps pick (`po`: the image's [`offsets`]).
#[inline(always)]
fn backward_row_generic(g: &ConvGeometry, po: &[u32], dz: &[f32], oy: usize, dwt: &mut [f32]) {
    let (op, k, pw) = (padded(g.o), g.k, g.w + 2 * g.padding);
    for (ox, d) in dz.chunks_exact(op).enumerate() {
        let base = oy * g.stride * pw + ox * g.stride;
        for ky in 0..k {
            let taps = &po[base + ky * pw..][..k];
            for (kx, &off) in taps.iter().enumerate() {
                if off != NONE {
                    let j = off as usize + ky * k + kx;
                    let row = &mut dwt[j * op..][..op];
                    for (r, v) in row.chunks_exact_mut(LANES).zip(d.chunks_exact(LANES)) {
                        for l in 0..LANES {
                            r[l] += v[l];
                        }
                    }
                }
            }
        }
    }
}

dispatch!(
    fn backward_row(g: &ConvGeometry, po: &[u32], dz: &[f32], oy: usize, dwt: &mut [f32]) => backward_row_generic
);

/// Forward pass: `tags` is `[n, h, w]` class indices (`g.c` classes), `w` is `[o, c, k, k]`;
/// returns `[n, o, oh, ow]`, bias added and `act` applied as [`crate::kernel::conv2d_forward`]
/// does. Output rows are split over rayon's threads (none inside [`crate::kernel::serially`]).
pub fn onehot_conv2d_forward(
    g: &ConvGeometry,
    tags: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    act: Activation,
) -> Vec<f32> {
    assert_eq!(tags.len(), g.n * g.hw(), "index image size");
    assert_eq!(w.len(), g.o * g.ckk(), "weight size");
    let wt = taps_major(g, w);
    let (o, op, ohw) = (g.o, padded(g.o), g.ohw());
    // Pixel-major accumulation ([n * oh, ow, padded(o)]), then transposed to planar output.
    let mut acc = vec![0.0f32; g.n * ohw * op];
    let po: Vec<Vec<u32>> = tags.chunks_exact(g.hw()).map(|t| offsets(g, t)).collect();
    let row = |(r, dst): (usize, &mut [f32])| forward_row(g, &po[r / g.oh], &wt, r % g.oh, dst);
    if threads() > 1 {
        acc.par_chunks_exact_mut(g.ow * op)
            .enumerate()
            .for_each(row);
    } else {
        acc.chunks_exact_mut(g.ow * op).enumerate().for_each(row);
    }
    let mut out = vec![0.0f32; g.n * o * ohw];
    for img in 0..g.n {
        let a = &acc[img * ohw * op..(img + 1) * ohw * op];
        let y = &mut out[img * o * ohw..(img + 1) * o * ohw];
        // Pixel by pixel: sequential reads, one sequential write stream per channel.
        for (p, px) in a.chunks_exact(op).enumerate() {
            for (oc, &v) in px[..o].iter().enumerate() {
                y[oc * ohw + p] = v;
            }
        }
        for (oc, plane) in y.chunks_exact_mut(ohw).enumerate() {
            let b = bias.map_or(0.0, |b| b[oc]);
            match act {
                Activation::Elu => simd::bias_elu(plane, b),
                Activation::Identity => simd::bias_add(plane, b),
            }
        }
    }
    out
}

/// Backward pass of [`onehot_conv2d_forward`]: from the layer's output `y` and the gradient `dy`
/// of the objective with respect to it (both `[n, o, oh, ow]`; with [`Activation::Elu`] the ELU's
/// derivative is applied here), the weight gradient `[o, c, k, k]` and the bias gradient `[o]`,
/// each only if asked for. Runs on the calling thread.
pub fn onehot_conv2d_backward(
    g: &ConvGeometry,
    tags: &[f32],
    y: &[f32],
    dy: &[f32],
    act: Activation,
    weight: bool,
    bias: bool,
) -> (Option<Vec<f32>>, Option<Vec<f32>>) {
    let (o, op, ohw) = (g.o, padded(g.o), g.ohw());
    assert_eq!(tags.len(), g.n * g.hw(), "index image size");
    assert_eq!(dy.len(), g.n * o * ohw, "output gradient size");
    assert_eq!(y.len(), dy.len(), "output size");
    let mut dz_plane = vec![0.0f32; o * ohw];
    // Pixel-major, padded lanes left at zero.
    let mut dz = vec![0.0f32; ohw * op];
    let mut dwt = vec![0.0f32; if weight { g.ckk() * op } else { 0 }];
    let mut db = vec![0.0f32; o];
    for img in 0..g.n {
        let span = img * o * ohw..(img + 1) * o * ohw;
        match act {
            Activation::Elu => simd::elu_grad(&dy[span.clone()], &y[span], &mut dz_plane),
            Activation::Identity => dz_plane.copy_from_slice(&dy[span]),
        }
        if bias {
            for (d, plane) in db.iter_mut().zip(dz_plane.chunks_exact(ohw)) {
                *d += simd::sum(plane);
            }
        }
        if !weight {
            continue;
        }
        for (p, px) in dz.chunks_exact_mut(op).enumerate() {
            for (oc, v) in px[..o].iter_mut().enumerate() {
                *v = dz_plane[oc * ohw + p];
            }
        }
        let po = offsets(g, &tags[img * g.hw()..(img + 1) * g.hw()]);
        for (oy, d) in dz.chunks_exact(g.ow * op).enumerate() {
            backward_row(g, &po, d, oy, &mut dwt);
        }
    }
    let dw = weight.then(|| {
        let taps = g.ckk();
        let mut dw = vec![0.0f32; o * taps];
        for j in 0..taps {
            for oc in 0..o {
                dw[oc * taps + j] = dwt[j * op + oc];
            }
        }
        dw
    });
    (dw, bias.then_some(db))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::{class_indices, max_rel_diff as max_rel, noise, one_hot};
    use crate::kernel::{conv2d_backward, conv2d_forward, Needs};

    fn tags(len: usize, c: usize, seed: u64) -> Vec<f32> {
        class_indices(len, c, seed)
    }

    fn onehot(g: &ConvGeometry, t: &[f32]) -> Vec<f32> {
        one_hot(t, g.c, g.hw())
    }

    /// Both passes against the dense kernels on the one-hot tensor, for strides, paddings and
    /// both activations; to rounding (the sums run in another order).
    #[test]
    fn matches_the_dense_kernels_on_the_one_hot_tensor() {
        for &(n, c, h, w, o, k, stride, padding) in &[
            (2, 29, 13, 21, 24, 5, 2, 0),
            (1, 5, 9, 9, 7, 3, 1, 1),
            (3, 4, 8, 11, 6, 3, 2, 1),
        ] {
            let g = ConvGeometry::new(&[n, c, h, w], &[o, c, k, k], stride, padding).unwrap();
            let t = tags(n * h * w, c, 11);
            let x = onehot(&g, &t);
            let wt = noise(o * g.ckk(), 12);
            let b = noise(o, 13);
            for act in [Activation::Elu, Activation::Identity] {
                let want = conv2d_forward(&g, &x, &wt, Some(&b), act);
                let got = onehot_conv2d_forward(&g, &t, &wt, Some(&b), act);
                assert!(max_rel(&got, &want) < 1e-5, "forward {act:?} {g:?}");
                let dy = noise(want.len(), 14);
                let needs = Needs {
                    input: false,
                    weight: true,
                    bias: true,
                };
                let dense = conv2d_backward(&g, &x, &wt, &want, &dy, act, needs);
                let (dw, db) = onehot_conv2d_backward(&g, &t, &got, &dy, act, true, true);
                let (dw, db) = (dw.unwrap(), db.unwrap());
                assert!(max_rel(&dw, &dense.weight.unwrap()) < 1e-5, "dw {act:?}");
                assert!(max_rel(&db, &dense.bias.unwrap()) < 1e-5, "db {act:?}");
            }
        }
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let g = ConvGeometry::new(&[3, 29, 15, 31], &[24, 29, 5, 5], 2, 0).unwrap();
        let t = tags(g.n * g.hw(), g.c, 21);
        let wt = noise(g.o * g.ckk(), 22);
        let b = noise(g.o, 23);
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| onehot_conv2d_forward(&g, &t, &wt, Some(&b), Activation::Elu))
        };
        assert_eq!(run(1), run(3));
        assert_eq!(run(1), crate::kernel::serially(|| run(2)));
    }

    #[test]
    fn only_what_is_asked_for_is_computed() {
        let g = ConvGeometry::new(&[1, 3, 6, 6], &[2, 3, 3, 3], 1, 0).unwrap();
        let t = tags(g.hw(), g.c, 31);
        let wt = noise(g.o * g.ckk(), 32);
        let y = onehot_conv2d_forward(&g, &t, &wt, None, Activation::Elu);
        let dy = noise(y.len(), 33);
        let (dw, db) = onehot_conv2d_backward(&g, &t, &y, &dy, Activation::Elu, false, true);
        assert!(dw.is_none() && db.is_some());
    }
}
