//! Lowering of one image `[c, h, w]` onto a *wide* patch matrix, and back.
//!
//! The zero-padded image is first split into its stride phases: plane `(ci, a, b)` holds the
//! padded pixels `(y*s + a, x*s + b)` of channel `ci` (for stride 1 there is one plane per
//! channel, the padded image itself). Kernel tap `(ki, kj)` then reads plane
//! `(ci, ki % s, kj % s)` shifted by `(ki / s, kj / s)`.
//!
//! Output pixels are indexed *wide*: `q = oh * pw + ow` with the plane width
//! `pw = out_w + (k - 1) / s`, so `ow` runs past the output's width. In that indexing every row of
//! the patch matrix (one per tap and channel, `r = (ci*k + ki)*k + kj`) is one contiguous slice of
//! one plane, and lowering is a `memcpy` per row instead of a copy per output row. The columns
//! `ow >= out_w` are padding: the forward pass drops them, the backward pass gives them a zero
//! gradient (so they add nothing to the weight gradient, and their share of the input gradient
//! is zero).

use crate::geometry::ConvGeometry;
use crate::simd;

/// Zeros after the last plane, so a kernel may read (and add zeros) up to this many wide pixels
/// past the end of a patch row.
pub(crate) const PLANE_SLACK: usize = 32;

/// Phase planes and patch-row offsets of one convolution's lowering.
#[derive(Debug, Clone)]
pub(crate) struct Lowering {
    /// The convolution.
    pub g: ConvGeometry,
    /// Phases per dimension: `min(stride, k)` (phases no tap reads are not built).
    phases: usize,
    /// Plane width, `out_w + (k - 1) / stride`: also the wide row length.
    pub pw: usize,
    /// Plane rows holding data, `out_h + (k - 1) / stride`.
    ph: usize,
    /// Floats per plane: `ph + 1` rows, so the last wide row's shifted reads stay inside.
    plane_len: usize,
    /// Wide pixels per image: `out_h * pw`.
    pub nq: usize,
    /// Start of each patch row's slice in the plane buffer, per row `r`.
    pub offsets: Vec<usize>,
}

impl Lowering {
    /// The lowering of convolution `g`.
    pub fn new(g: &ConvGeometry) -> Self {
        let (s, k) = (g.stride, g.k);
        let phases = s.min(k);
        let d = (k - 1) / s;
        let (pw, ph) = (g.ow + d, g.oh + d);
        let plane_len = (ph + 1) * pw;
        let mut offsets = Vec::with_capacity(g.ckk());
        for ci in 0..g.c {
            for ki in 0..k {
                for kj in 0..k {
                    let plane = (ci * phases + ki % s) * phases + kj % s;
                    offsets.push(plane * plane_len + (ki / s) * pw + kj / s);
                }
            }
        }
        Self {
            g: *g,
            phases,
            pw,
            ph,
            plane_len,
            nq: g.oh * pw,
            offsets,
        }
    }

    /// Floats of one image's planes, with [`PLANE_SLACK`] zeros after the last plane.
    pub fn planes_len(&self) -> usize {
        self.g.c * self.phases * self.phases * self.plane_len + PLANE_SLACK
    }

    /// Length of a padded row buffer: the padded image row, and every plane column of it.
    fn padded_row_len(&self) -> usize {
        (self.g.w + 2 * self.g.padding).max(self.g.stride * self.pw)
    }

    /// Splits image `x` (`[c, h, w]`) into its zero-padded phase planes (`planes_len()` floats).
    pub fn fill_planes(&self, x: &[f32], planes: &mut [f32]) {
        let g = &self.g;
        let (s, pad, pw, ph) = (g.stride, g.padding, self.pw, self.ph);
        let (phases, plane_len) = (self.phases, self.plane_len);
        let end = planes.len();
        planes[end - PLANE_SLACK..].fill(0.0);
        if s == 1 && pad == 0 {
            // Unpadded stride 1: a channel's plane is its image (pw = w, ph = h), then a zero row.
            let hw = g.hw();
            for (ci, plane) in planes.chunks_exact_mut(plane_len).take(g.c).enumerate() {
                plane[..hw].copy_from_slice(&x[ci * hw..(ci + 1) * hw]);
                plane[hw..].fill(0.0);
            }
            return;
        }
        // One padded image row: zero borders, the image row copied in at `pad`.
        let mut prow = vec![0.0f32; self.padded_row_len()];
        for ci in 0..g.c {
            let xc = &x[ci * g.hw()..(ci + 1) * g.hw()];
            for a in 0..phases {
                let first = (ci * phases + a) * phases;
                let group = &mut planes[first * plane_len..(first + phases) * plane_len];
                for y in 0..ph + 1 {
                    let i = (y * s + a).checked_sub(pad).filter(|&i| i < g.h && y < ph);
                    let Some(i) = i else {
                        for b in 0..phases {
                            group[b * plane_len + y * pw..b * plane_len + (y + 1) * pw].fill(0.0);
                        }
                        continue;
                    };
                    let xrow = &xc[i * g.w..(i + 1) * g.w];
                    if pad == 0 && (s, phases) == (2, 2) {
                        // Unpadded: split the image row itself.
                        let (even, odd) = group.split_at_mut(plane_len);
                        split_row(
                            xrow,
                            &mut even[y * pw..(y + 1) * pw],
                            &mut odd[y * pw..(y + 1) * pw],
                        );
                        continue;
                    }
                    prow[pad..pad + g.w].copy_from_slice(xrow);
                    match (s, phases) {
                        (1, _) => group[y * pw..(y + 1) * pw].copy_from_slice(&prow[..pw]),
                        (2, 2) => {
                            let (even, odd) = group.split_at_mut(plane_len);
                            simd::split2(
                                &prow,
                                &mut even[y * pw..(y + 1) * pw],
                                &mut odd[y * pw..(y + 1) * pw],
                            );
                        }
                        _ => {
                            for b in 0..phases {
                                let row = &mut group[b * plane_len + y * pw..][..pw];
                                for (x, d) in row.iter_mut().enumerate() {
                                    *d = prow[x * s + b];
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// Writes wide pixels `q0..q1` of the image whose planes are `planes` into columns
    /// `c0..c0 + (q1 - q0)` of the patch matrix `col` (row length `ld`).
    pub fn lower(
        &self,
        planes: &[f32],
        q0: usize,
        q1: usize,
        col: &mut [f32],
        ld: usize,
        c0: usize,
    ) {
        let n = q1 - q0;
        for (r, &off) in self.offsets.iter().enumerate() {
            col[r * ld + c0..r * ld + c0 + n].copy_from_slice(&planes[off + q0..off + q1]);
        }
    }

    /// The adjoint of [`Self::lower`] over all wide pixels: adds columns `c0..c0 + nq` of the
    /// patch-matrix gradient `col` (row length `ld`) onto the plane gradient `planes`.
    pub fn lower_adjoint(&self, col: &[f32], ld: usize, c0: usize, planes: &mut [f32]) {
        let n = self.nq;
        for (r, &off) in self.offsets.iter().enumerate() {
            simd::add_assign(
                &mut planes[off..off + n],
                &col[r * ld + c0..r * ld + c0 + n],
            );
        }
    }

    /// The adjoint of [`Self::fill_planes`]: writes the image gradient `dx` (`[c, h, w]`) from
    /// the plane gradient (each image pixel lives in at most one plane; pixels that no tap reads
    /// get zero).
    pub fn unfill_planes(&self, planes: &[f32], dx: &mut [f32]) {
        let g = &self.g;
        let (s, pad, pw) = (g.stride, g.padding, self.pw);
        let (phases, plane_len) = (self.phases, self.plane_len);
        if s == 1 && pad == 0 {
            // Unpadded stride 1: a channel's image is the start of its plane.
            let hw = g.hw();
            for (ci, plane) in planes.chunks_exact(plane_len).take(g.c).enumerate() {
                dx[ci * hw..(ci + 1) * hw].copy_from_slice(&plane[..hw]);
            }
            return;
        }
        // Positions of the padded row that no plane column covers stay zero.
        let mut prow = vec![0.0f32; self.padded_row_len()];
        for ci in 0..g.c {
            for i in 0..g.h {
                let row = &mut dx[ci * g.hw() + i * g.w..ci * g.hw() + (i + 1) * g.w];
                let (a, y) = ((i + pad) % s, (i + pad) / s);
                if a >= phases || y >= self.ph {
                    row.fill(0.0);
                    continue;
                }
                let first = (ci * phases + a) * phases;
                let plane_row = |b: usize| &planes[(first + b) * plane_len + y * pw..][..pw];
                if pad == 0 && (s, phases) == (2, 2) {
                    // Unpadded: interleave straight into the image row.
                    interleave_row(plane_row(0), plane_row(1), row);
                    continue;
                }
                match (s, phases) {
                    (1, _) => prow[..pw].copy_from_slice(plane_row(0)),
                    (2, 2) => simd::interleave2(plane_row(0), plane_row(1), &mut prow),
                    _ => {
                        for b in 0..phases {
                            for (x, &v) in plane_row(b).iter().enumerate() {
                                prow[x * s + b] = v;
                            }
                        }
                    }
                }
                row.copy_from_slice(&prow[pad..pad + g.w]);
            }
        }
    }
}

/// `even[j] = src[2j]` and `odd[j] = src[2j + 1]` (`even` and `odd` of one length), zero past
/// `src`'s end.
fn split_row(src: &[f32], even: &mut [f32], odd: &mut [f32]) {
    let pairs = (src.len() / 2).min(even.len());
    simd::split2(&src[..2 * pairs], &mut even[..pairs], &mut odd[..pairs]);
    even[pairs..].fill(0.0);
    odd[pairs..].fill(0.0);
    if let (Some(e), Some(&v)) = (even.get_mut(pairs), src.get(2 * pairs)) {
        *e = v;
    }
}

/// The adjoint of [`split_row`]: `dst[2j] = even[j]`, `dst[2j + 1] = odd[j]`, zero past the
/// pixels the two cover.
fn interleave_row(even: &[f32], odd: &[f32], dst: &mut [f32]) {
    let pairs = (dst.len() / 2).min(even.len());
    simd::interleave2(&even[..pairs], &odd[..pairs], &mut dst[..2 * pairs]);
    dst[2 * pairs..].fill(0.0);
    if let (Some(d), Some(&v)) = (dst.get_mut(2 * pairs), even.get(pairs)) {
        *d = v;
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

    const SHAPES: &[(usize, usize, usize, usize, usize)] = &[
        (5, 7, 3, 1, 1),
        (9, 8, 5, 2, 0),
        (6, 11, 5, 2, 2),
        (4, 4, 3, 3, 1),
        (7, 5, 1, 2, 0),
        (10, 9, 5, 3, 2),
        (8, 8, 2, 2, 1),
        (31, 98, 5, 2, 0),
        // Unpadded (the planes' own copies), odd and even widths, PilotNet's among them.
        (61, 197, 5, 2, 0),
        (29, 97, 5, 2, 0),
        (6, 10, 5, 2, 0),
        (7, 9, 2, 2, 0),
        (5, 22, 3, 1, 0),
        (3, 20, 3, 1, 0),
        (6, 9, 3, 1, 2),
    ];

    /// The convolution of `c` channels with `shape` = (h, w, k, stride, padding), its lowering,
    /// an image of distinct values and the planes filled from it (NaN before, so nothing is left
    /// unwritten).
    fn filled(
        c: usize,
        (h, w, k, s, pad): (usize, usize, usize, usize, usize),
    ) -> (ConvGeometry, Lowering, Vec<f32>, Vec<f32>) {
        let g = ConvGeometry::new(&[1, c, h, w], &[1, c, k, k], s, pad).unwrap();
        let l = Lowering::new(&g);
        let x: Vec<f32> = (0..c * h * w).map(|i| i as f32 + 1.0).collect();
        let mut planes = vec![f32::NAN; l.planes_len()];
        l.fill_planes(&x, &mut planes);
        (g, l, x, planes)
    }

    /// Every float of the planes: plane `(ci, a, b)` at `(y, x)` holds padded pixel
    /// `(y * s + a, x * s + b)` of channel `ci` (zero off the image), its last row and the slack
    /// are zeros.
    #[test]
    fn planes_hold_the_padded_image_and_zeros_elsewhere() {
        for &(h, w, k, s, pad) in SHAPES {
            let (g, l, x, planes) = filled(3, (h, w, k, s, pad));
            let mut want = vec![0.0f32; l.planes_len()];
            for ci in 0..g.c {
                for a in 0..l.phases {
                    for b in 0..l.phases {
                        let plane = (ci * l.phases + a) * l.phases + b;
                        for y in 0..l.ph {
                            for xx in 0..l.pw {
                                let (i, j) = (y * s + a, xx * s + b);
                                let inside =
                                    (pad..pad + h).contains(&i) && (pad..pad + w).contains(&j);
                                if inside {
                                    want[plane * l.plane_len + y * l.pw + xx] =
                                        x[ci * h * w + (i - pad) * w + j - pad];
                                }
                            }
                        }
                    }
                }
            }
            assert_eq!(planes, want, "{g:?}");
        }
    }

    /// Every pixel of the image gradient: the plane value where padded pixel `(i + pad, j + pad)`
    /// lives (phase `(i + pad) % s`, `(j + pad) % s`, at `(i + pad) / s`, `(j + pad) / s`), zero
    /// where no plane holds it.
    #[test]
    fn unfilled_pixels_are_read_from_their_plane() {
        for &(h, w, k, s, pad) in SHAPES {
            let g = ConvGeometry::new(&[1, 3, h, w], &[1, 3, k, k], s, pad).unwrap();
            let l = Lowering::new(&g);
            let planes: Vec<f32> = (0..l.planes_len()).map(|i| i as f32 + 0.5).collect();
            let mut dx = vec![f32::NAN; 3 * h * w];
            l.unfill_planes(&planes, &mut dx);
            for ci in 0..g.c {
                for i in 0..h {
                    for j in 0..w {
                        let (pi, pj) = (i + pad, j + pad);
                        let (a, b, y, xx) = (pi % s, pj % s, pi / s, pj / s);
                        let held = a < l.phases && b < l.phases && y < l.ph && xx < l.pw;
                        let plane = (ci * l.phases + a) * l.phases + b;
                        let want = if held {
                            planes[plane * l.plane_len + y * l.pw + xx]
                        } else {
                            0.0
                        };
                        assert_eq!(dx[ci * h * w + i * w + j], want, "{g:?} {ci} {i} {j}");
                    }
                }
            }
        }
    }

    #[test]
    fn wide_columns_hold_the_patches() {
        for &(h, w, k, s, pad) in SHAPES {
            let (g, l, x, planes) = filled(2, (h, w, k, s, pad));
            for (q0, q1) in [(0, l.nq), (1, l.nq), (0, l.nq / 2 + 1), (l.nq / 3, l.nq)] {
                let ld = q1 - q0 + 3;
                let mut col = vec![f32::NAN; g.ckk() * ld];
                l.lower(&planes, q0, q1, &mut col, ld, 2);
                for r in 0..g.ckk() {
                    for q in q0..q1 {
                        let (oh, ow) = (q / l.pw, q % l.pw);
                        let v = col[r * ld + 2 + q - q0];
                        assert!(!v.is_nan(), "{g:?} r={r} q={q}");
                        if ow < g.ow {
                            assert_eq!(v, tap(&g, &x, r, oh * g.ow + ow), "{g:?} r={r} q={q}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn backward_is_the_adjoint_of_forward_on_real_columns() {
        // <lower(fill(x)), c> == <x, unfill(lower_adjoint(c))> for c zero on the padding columns.
        for &(h, w, k, s, pad) in SHAPES {
            let g = ConvGeometry::new(&[1, 2, h, w], &[1, 2, k, k], s, pad).unwrap();
            let l = Lowering::new(&g);
            let x: Vec<f32> = (0..2 * h * w)
                .map(|i| ((i * 7) % 13) as f32 - 6.0)
                .collect();
            let c: Vec<f32> = (0..g.ckk() * l.nq)
                .map(|i| {
                    if i % l.nq % l.pw < g.ow {
                        ((i * 5) % 11) as f32 - 5.0
                    } else {
                        0.0
                    }
                })
                .collect();
            let mut planes = vec![0.0; l.planes_len()];
            l.fill_planes(&x, &mut planes);
            let mut col = vec![0.0; c.len()];
            l.lower(&planes, 0, l.nq, &mut col, l.nq, 0);
            let lhs: f32 = col.iter().zip(&c).map(|(a, b)| a * b).sum();
            let mut dplanes = vec![0.0; l.planes_len()];
            l.lower_adjoint(&c, l.nq, 0, &mut dplanes);
            let mut dx = vec![f32::NAN; x.len()];
            l.unfill_planes(&dplanes, &mut dx);
            let rhs: f32 = dx.iter().zip(&x).map(|(a, b)| a * b).sum();
            assert_eq!(lhs, rhs, "{g:?}");
        }
    }
}
