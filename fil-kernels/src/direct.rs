//! Implicit-GEMM convolution kernels for AVX-512: the three products of a convolution computed
//! straight from the phase planes of [`crate::lowering`], with no patch matrix in between.
//!
//! Patch row `r` of wide pixel `q` is `planes[offsets[r] + q]`, so a tile of 16 or 32 consecutive
//! wide pixels of one patch row is one or two unaligned vector loads. Each kernel keeps a tile of
//! 24 accumulators in registers:
//!
//! - forward, `y[o, q] = sum_r w[o, r] * patch[r, q]`: 32 pixels x 12 output channels (or, for
//!   small outputs, 16 to 48 channels on the lanes x 8 real pixels of a row), the weights
//!   repacked once per batch (read as they are for one image);
//! - weight gradient, `dw[o, r] = sum_q gz[o, q] * patch[r, q]`: up to 64 output channels (vector
//!   lanes, from a pixel-major copy of `gz`) x 6 to 24 patch rows, accumulated over the pixels;
//! - input gradient, `dpatch[r, q] = sum_o w[o, r] * gz[o, q]`: 32 pixels x 12 patch rows, added
//!   straight onto the plane gradient (the col2im step fused into the epilogue).
//!
//! Every kernel runs whole vectors: reads past the last wide pixel land in the planes' zero slack,
//! results there are dropped, and the gradients are zero on those pixels, so nothing leaks in.
//! The caller checks [`available`] first; the portable path is the `gemm` one in
//! [`crate::kernel`].

use crate::lowering::{Lowering, PLANE_SLACK};

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// Output channels per forward tile.
const NR: usize = 12;
/// Lanes of a vector.
const L: usize = 16;
/// Output channels per weight-gradient tile (four vectors).
const WG_LANES: usize = 64;

/// True when this CPU runs these kernels (AVX-512F).
pub(crate) fn available() -> bool {
    crate::simd::level() == crate::simd::Level::V4
}

/// The forward's weights: `[o, ckk]` as they are (for a single image, where repacking would cost
/// more than it saves), or repacked in blocks of [`NR`] channels, `[block][r][NR]`, zero-padded,
/// so each tile reads one contiguous stream.
pub(crate) enum Weights<'a> {
    /// `[o, ckk]`, row-major.
    Rows(&'a [f32]),
    /// [`pack_blocks`]'s layout.
    Packed(&'a [f32]),
}

/// `w` (`[o, ckk]`) packed into blocks of [`NR`] channels, for [`Weights::Packed`].
pub(crate) fn pack_blocks(w: &[f32], o: usize, ckk: usize) -> Vec<f32> {
    let mut p = vec![0.0; o.div_ceil(NR) * ckk * NR];
    for (block, dst) in p.chunks_exact_mut(ckk * NR).enumerate() {
        let rows = &w[block * NR * ckk..o.min((block + 1) * NR) * ckk];
        for (r, d) in dst.chunks_exact_mut(NR).enumerate() {
            for (j, v) in d.iter_mut().zip(rows.chunks_exact(ckk)) {
                *j = v[r];
            }
        }
    }
    p
}

impl Weights<'_> {
    /// Whether the data holds what `o` channels of `ckk` weights need.
    fn fits(&self, o: usize, ckk: usize) -> bool {
        match self {
            Weights::Rows(w) => w.len() >= o * ckk,
            Weights::Packed(p) => p.len() >= o.div_ceil(NR) * ckk * NR,
        }
    }

    /// Where channel `block * NR + j`'s weights are: for [`Weights::Rows`], patch row `r` at
    /// `ptrs[j] + r` (channels past `o` point at real weights; their outputs are garbage); for
    /// [`Weights::Packed`], at `ptrs[0] + r * NR + j`.
    fn block(&self, block: usize, o: usize, ckk: usize) -> [*const f32; NR] {
        match self {
            Weights::Rows(w) => std::array::from_fn(|j| {
                let oc = block * NR + j;
                w[if oc < o { oc * ckk } else { 0 }..].as_ptr()
            }),
            Weights::Packed(p) => [p[block * ckk * NR..].as_ptr(); NR],
        }
    }
}

/// Rows of the forward's output buffer: `o` rounded up to 4.
pub(crate) fn forward_rows(o: usize) -> usize {
    o.next_multiple_of(4)
}

/// Row length that holds `n` pixels in whole vectors.
pub(crate) fn padded(n: usize) -> usize {
    n.next_multiple_of(L)
}

/// `yw[oc * ld + p] = sum_r w[oc, r] * patch[r, q0 + p]` for `p` in `0..padded(q1 - q0)` and
/// every `oc` below [`forward_rows`]`(o)` (rows and pixels past the real ones hold garbage).
///
/// `planes` is one image's planes.
pub(crate) fn forward(
    l: &Lowering,
    planes: &[f32],
    w_src: &Weights,
    q0: usize,
    q1: usize,
    yw: &mut [f32],
    ld: usize,
) {
    let (o, ckk, n) = (l.g.o, l.g.ckk(), q1 - q0);
    assert!(available() && q0 <= q1 && q1 <= l.nq && planes.len() >= l.planes_len());
    assert!(ld >= padded(n) && yw.len() >= forward_rows(o) * ld);
    assert!(w_src.fits(o, ckk) && padded(n) - n < PLANE_SLACK);
    // SAFETY: AVX-512F is present; every read is below offsets[r] + q1 + 15 < planes.len()
    // (the slack) or inside w (Weights::block), every write inside yw's forward_rows(o) rows of
    // ld >= padded(n) floats.
    #[cfg(target_arch = "x86_64")]
    unsafe {
        let a = planes.as_ptr().add(q0);
        for p in (0..n).step_by(2 * L) {
            let two = n - p > L;
            for block in 0..o.div_ceil(NR) {
                let w = &w_src.block(block, o, ckk);
                let out = yw.as_mut_ptr().add(block * NR * ld + p);
                let rows = (o - block * NR).min(NR).next_multiple_of(4);
                let offs = &l.offsets;
                let packed = matches!(w_src, Weights::Packed(_));
                macro_rules! tile {
                    ($mv:literal, $n:literal) => {
                        if packed {
                            fwd_tile::<$mv, $n, true>(a.add(p), offs, w, out, ld)
                        } else {
                            fwd_tile::<$mv, $n, false>(a.add(p), offs, w, out, ld)
                        }
                    };
                }
                match (two, rows) {
                    (true, 12) => tile!(2, 12),
                    (true, 8) => tile!(2, 8),
                    (true, _) => tile!(2, 4),
                    (false, 12) => tile!(1, 12),
                    (false, 8) => tile!(1, 8),
                    (false, _) => tile!(1, 4),
                }
            }
        }
    }
}

/// One forward tile: `MV` vectors of pixels x `N` output channels, over every patch row (weights
/// as [`Weights::block`] gives them).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::needless_range_loop)] // two accumulator rows indexed by the same unrolled j
unsafe fn fwd_tile<const MV: usize, const N: usize, const PACKED: bool>(
    a: *const f32,
    offsets: &[usize],
    w: &[*const f32; NR],
    out: *mut f32,
    ld: usize,
) {
    let mut acc = [[_mm512_setzero_ps(); N]; MV];
    for (r, &off) in offsets.iter().enumerate() {
        // Loads as plain values (not an array), so they stay in registers.
        let ap = a.add(off);
        let a0 = _mm512_loadu_ps(ap);
        let a1 = if MV > 1 {
            _mm512_loadu_ps(ap.add(L))
        } else {
            a0
        };
        for j in 0..N {
            // Packed: one pointer and constant offsets (fewer registers in the loop).
            let b = _mm512_set1_ps(if PACKED {
                *w[0].add(r * NR + j)
            } else {
                *w[j].add(r)
            });
            acc[0][j] = _mm512_fmadd_ps(a0, b, acc[0][j]);
            if MV > 1 {
                acc[MV - 1][j] = _mm512_fmadd_ps(a1, b, acc[MV - 1][j]);
            }
        }
    }
    for j in 0..N {
        for (v, row) in acc.iter().enumerate() {
            _mm512_storeu_ps(out.add(j * ld + L * v), row[j]);
        }
    }
}

/// Pixels per channel-lane forward tile: consecutive pixels of one output row.
const LANE_PIXELS: usize = 8;

/// Whether the channel-lane forward ([`forward_lanes`]) costs clearly fewer vector operations
/// than the pixel-lane one for this convolution: small outputs, where whole pixel vectors would
/// be mostly padding, and channel counts that fill whole vectors.
pub(crate) fn lanes_pay(l: &Lowering) -> bool {
    let g = &l.g;
    let pixel = padded(l.nq) / L * forward_rows(g.o);
    let lanes = wgrad_lanes(g.o) / L * g.oh * g.ow.next_multiple_of(LANE_PIXELS);
    10 * lanes < 9 * pixel
}

/// Weights `[o, ckk]` transposed to `[r][lanes]` (`lanes = `[`wgrad_lanes`]`(o)`, zeros past
/// `o`), for [`forward_lanes`].
pub(crate) fn pack_lanes(w: &[f32], o: usize, ckk: usize) -> Vec<f32> {
    let lanes = wgrad_lanes(o);
    let mut p = vec![0.0; ckk * lanes];
    for (r, dst) in p.chunks_exact_mut(lanes).enumerate() {
        for (oc, d) in dst[..o].iter_mut().enumerate() {
            *d = w[oc * ckk + r];
        }
    }
    p
}

/// Floats of [`forward_lanes`]'s output: every output pixel plus one tile's overhang, times the
/// lanes.
pub(crate) fn lanes_out_len(l: &Lowering) -> usize {
    (l.g.ohw() + LANE_PIXELS) * wgrad_lanes(l.g.o)
}

/// The forward with output channels on the vector lanes: `yt[p * lanes + oc] = sum_r w[oc, r] *
/// patch[r, p]` for every real output pixel `p` of one image (pixel-major; entries past the real
/// channels, and past the last pixel, are garbage). Only real pixels are computed, in tiles of
/// [`LANE_PIXELS`] consecutive pixels of one output row.
///
/// `wt` is [`pack_lanes`]'s output, `planes` the image's planes.
pub(crate) fn forward_lanes(l: &Lowering, planes: &[f32], wt: &[f32], yt: &mut [f32]) {
    let g = &l.g;
    let (lanes, ckk) = (wgrad_lanes(g.o), g.ckk());
    assert!(available() && planes.len() >= l.planes_len());
    assert!(wt.len() >= ckk * lanes && yt.len() >= lanes_out_len(l));
    const { assert!(LANE_PIXELS <= PLANE_SLACK) };
    // SAFETY: AVX-512F is present; plane reads stay below offsets[r] + nq + LANE_PIXELS, inside
    // the slack; weight reads below ckk * lanes; writes below (ohw + LANE_PIXELS) * lanes.
    #[cfg(target_arch = "x86_64")]
    unsafe {
        for y in 0..g.oh {
            for x0 in (0..g.ow).step_by(LANE_PIXELS) {
                let a = planes.as_ptr().add(y * l.pw + x0);
                let out = yt.as_mut_ptr().add((y * g.ow + x0) * lanes);
                let mut c0 = 0;
                while c0 < lanes {
                    // Two or three vectors of channels per tile (four would leave no registers).
                    let left = (lanes - c0) / L;
                    let mv = if left == 4 { 2 } else { left.min(3) };
                    let (w, o) = (wt.as_ptr().add(c0), out.add(c0));
                    match mv {
                        3 => lanes_tile::<3>(a, &l.offsets, w, lanes, o),
                        2 => lanes_tile::<2>(a, &l.offsets, w, lanes, o),
                        _ => lanes_tile::<1>(a, &l.offsets, w, lanes, o),
                    }
                    c0 += mv * L;
                }
            }
        }
    }
}

/// One channel-lane forward tile: `MV` vectors of channels x [`LANE_PIXELS`] pixels, over every
/// patch row.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::needless_range_loop)] // accumulator rows indexed by the same unrolled j
unsafe fn lanes_tile<const MV: usize>(
    a: *const f32,
    offsets: &[usize],
    w: *const f32,
    lanes: usize,
    out: *mut f32,
) {
    let mut acc = [[_mm512_setzero_ps(); LANE_PIXELS]; MV];
    for (r, &off) in offsets.iter().enumerate() {
        // Loads as plain values (not an array), so they stay in registers.
        let wp = w.add(r * lanes);
        let w0 = _mm512_loadu_ps(wp);
        let w1 = if MV > 1 {
            _mm512_loadu_ps(wp.add(L))
        } else {
            w0
        };
        let w2 = if MV > 2 {
            _mm512_loadu_ps(wp.add(2 * L))
        } else {
            w0
        };
        let ap = a.add(off);
        for j in 0..LANE_PIXELS {
            let b = _mm512_set1_ps(*ap.add(j));
            acc[0][j] = _mm512_fmadd_ps(w0, b, acc[0][j]);
            if MV > 1 {
                acc[1.min(MV - 1)][j] = _mm512_fmadd_ps(w1, b, acc[1.min(MV - 1)][j]);
            }
            if MV > 2 {
                acc[2.min(MV - 1)][j] = _mm512_fmadd_ps(w2, b, acc[2.min(MV - 1)][j]);
            }
        }
    }
    for j in 0..LANE_PIXELS {
        for (v, row) in acc.iter().enumerate() {
            _mm512_storeu_ps(out.add(j * lanes + L * v), row[j]);
        }
    }
}

/// Lanes of the weight gradient's channel dimension: `o` rounded up to a vector.
pub(crate) fn wgrad_lanes(o: usize) -> usize {
    o.next_multiple_of(L)
}

/// Patch rows of the weight-gradient buffer: `ckk` rounded up to the widest tile.
pub(crate) fn wgrad_rows(ckk: usize) -> usize {
    ckk.next_multiple_of(24)
}

/// `dwt[r * lanes + oc] += sum_q gzt[q * lanes + oc] * patch[r, q]` over the real wide pixels
/// of one image (the padding ones have a zero gradient), for every `r` below [`wgrad_rows`]`(ckk)` (rows past `ckk` hold garbage) and
/// `oc` below `lanes = `[`wgrad_lanes`]`(o)`.
///
/// `gzt` is the output gradient pixel-major, zero on the padding channels (lanes from `o`); only
/// the real pixels are read.
pub(crate) fn wgrad(l: &Lowering, planes: &[f32], gzt: &[f32], dwt: &mut [f32]) {
    let (o, ckk, nq) = (l.g.o, l.g.ckk(), l.nq);
    let lanes = wgrad_lanes(o);
    let rows = wgrad_rows(ckk);
    assert!(available() && planes.len() >= l.planes_len());
    assert!(gzt.len() >= nq * lanes && dwt.len() >= rows * lanes);
    // Patch rows past ckk read row 0's pixels (in bounds); their sums land in dwt's spare rows.
    let offset = |r: usize| if r < ckk { l.offsets[r] } else { 0 };
    // Only the real pixels: the padding ones have a zero gradient.
    let pix = (l.g.oh, l.pw, l.g.ow);
    // SAFETY: AVX-512F is present; reads stay below offsets[r] + nq <= planes.len() and
    // gzt[nq * lanes]; writes inside dwt's rows x lanes.
    #[cfg(target_arch = "x86_64")]
    unsafe {
        let base = planes.as_ptr();
        for c0 in (0..lanes).step_by(WG_LANES) {
            let mv = ((lanes - c0) / L).min(WG_LANES / L);
            let gz = gzt.as_ptr().add(c0);
            match mv {
                4 => wgrad_rows_of::<4, 6>(base, &offset, rows, gz, lanes, pix, dwt, c0),
                3 => wgrad_rows_of::<3, 8>(base, &offset, rows, gz, lanes, pix, dwt, c0),
                2 => wgrad_rows_of::<2, 12>(base, &offset, rows, gz, lanes, pix, dwt, c0),
                _ => wgrad_rows_of::<1, 24>(base, &offset, rows, gz, lanes, pix, dwt, c0),
            }
        }
    }
}

/// All patch-row tiles of one channel block (`MV` vectors from lane `c0`) of the weight gradient.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f")]
unsafe fn wgrad_rows_of<const MV: usize, const N: usize>(
    base: *const f32,
    offset: &impl Fn(usize) -> usize,
    rows: usize,
    gz: *const f32,
    lanes: usize,
    (oh, pw, ow): (usize, usize, usize),
    dwt: &mut [f32],
    c0: usize,
) {
    for r0 in (0..rows).step_by(N) {
        let b: [*const f32; N] = std::array::from_fn(|j| base.add(offset(r0 + j)));
        let out = dwt.as_mut_ptr().add(r0 * lanes + c0);
        let mut acc = [[_mm512_setzero_ps(); N]; MV];
        for j in 0..N {
            for (v, row) in acc.iter_mut().enumerate() {
                row[j] = _mm512_loadu_ps(out.add(j * lanes + L * v));
            }
        }
        for y in 0..oh {
            for q in y * pw..y * pw + ow {
                // Loads as plain values (not an array), so they stay in registers.
                let gp = gz.add(q * lanes);
                let a0 = _mm512_loadu_ps(gp);
                let a1 = if MV > 1 {
                    _mm512_loadu_ps(gp.add(L))
                } else {
                    a0
                };
                let a2 = if MV > 2 {
                    _mm512_loadu_ps(gp.add(2 * L))
                } else {
                    a0
                };
                let a3 = if MV > 3 {
                    _mm512_loadu_ps(gp.add(3 * L))
                } else {
                    a0
                };
                for j in 0..N {
                    let bj = _mm512_set1_ps(*b[j].add(q));
                    acc[0][j] = _mm512_fmadd_ps(a0, bj, acc[0][j]);
                    if MV > 1 {
                        acc[1.min(MV - 1)][j] = _mm512_fmadd_ps(a1, bj, acc[1.min(MV - 1)][j]);
                    }
                    if MV > 2 {
                        acc[2.min(MV - 1)][j] = _mm512_fmadd_ps(a2, bj, acc[2.min(MV - 1)][j]);
                    }
                    if MV > 3 {
                        acc[3.min(MV - 1)][j] = _mm512_fmadd_ps(a3, bj, acc[3.min(MV - 1)][j]);
                    }
                }
            }
        }
        for j in 0..N {
            for (v, row) in acc.iter().enumerate() {
                _mm512_storeu_ps(out.add(j * lanes + L * v), row[j]);
            }
        }
    }
}

/// Weights `[o, ckk]` with each row padded to `ckk` rounded up to [`NR`] (zeros), for
/// [`igrad`].
pub(crate) fn pack_igrad(w: &[f32], o: usize, ckk: usize) -> Vec<f32> {
    let ld = ckk.next_multiple_of(NR);
    let mut p = vec![0.0; o * ld];
    for oc in 0..o {
        p[oc * ld..oc * ld + ckk].copy_from_slice(&w[oc * ckk..(oc + 1) * ckk]);
    }
    p
}

/// `dplanes[offsets[r] + q] += sum_o w[o, r] * gz[o * ld + q]` for every patch row `r` and wide
/// pixel `q` of one image (in whole vectors: `gz` must be zero from column `nq` to
/// [`padded`]`(nq)`, and on the padding pixels).
///
/// `wi` is [`pack_igrad`]'s output.
pub(crate) fn igrad(l: &Lowering, gz: &[f32], ld: usize, wi: &[f32], dplanes: &mut [f32]) {
    let (o, ckk, nq) = (l.g.o, l.g.ckk(), l.nq);
    let wld = ckk.next_multiple_of(NR);
    assert!(available() && dplanes.len() >= l.planes_len());
    assert!(ld >= padded(nq) && gz.len() >= o * ld && wi.len() >= o * wld);
    assert!(padded(nq) - nq < PLANE_SLACK);
    // SAFETY: AVX-512F is present; gz reads stay below o * ld, weight reads below o * wld;
    // plane updates below offsets[r] + padded(nq) <= dplanes.len() (the slack). Rows past ckk
    // have zero weights and add zeros at offset 0.
    #[cfg(target_arch = "x86_64")]
    unsafe {
        let base = dplanes.as_mut_ptr();
        for r0 in (0..ckk).step_by(NR) {
            let dst: [*mut f32; NR] = std::array::from_fn(|j| {
                let r = r0 + j;
                base.add(if r < ckk { l.offsets[r] } else { 0 })
            });
            let w = wi.as_ptr().add(r0);
            for p in (0..nq).step_by(2 * L) {
                let g = gz.as_ptr().add(p);
                if nq - p > L {
                    igrad_tile::<2>(g, ld, o, w, wld, &dst, p);
                } else {
                    igrad_tile::<1>(g, ld, o, w, wld, &dst, p);
                }
            }
        }
    }
}

/// One input-gradient tile: `MV` vectors of pixels (from `p`) x [`NR`] patch rows, over the
/// output channels, added onto the plane gradient.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::needless_range_loop)] // two accumulator rows indexed by the same unrolled j
unsafe fn igrad_tile<const MV: usize>(
    gz: *const f32,
    ld: usize,
    o: usize,
    w: *const f32,
    wld: usize,
    dst: &[*mut f32; NR],
    p: usize,
) {
    let mut acc = [[_mm512_setzero_ps(); NR]; MV];
    for oc in 0..o {
        // Loads as plain values (not an array), so they stay in registers.
        let gp = gz.add(oc * ld);
        let a0 = _mm512_loadu_ps(gp);
        let a1 = if MV > 1 {
            _mm512_loadu_ps(gp.add(L))
        } else {
            a0
        };
        let wp = w.add(oc * wld);
        for j in 0..NR {
            let b = _mm512_set1_ps(*wp.add(j));
            acc[0][j] = _mm512_fmadd_ps(a0, b, acc[0][j]);
            if MV > 1 {
                acc[MV - 1][j] = _mm512_fmadd_ps(a1, b, acc[MV - 1][j]);
            }
        }
    }
    for (j, &d) in dst.iter().enumerate() {
        for (v, row) in acc.iter().enumerate() {
            let at = d.add(p + L * v);
            _mm512_storeu_ps(at, _mm512_add_ps(_mm512_loadu_ps(at), row[j]));
        }
    }
}
