//! Resizing to the dataset's `--size`, one rule per kind of image:
//!
//! - colour (`rgb8`): **area** resampling. Each output pixel is the mean of the source area it
//!   covers, every source pixel weighted by the fraction of it inside (separable: along columns,
//!   then along rows; f32 sums in a fixed order, rounded half up), so downscaling averages without
//!   aliasing and upscaling blends at most two neighbours per axis.
//! - depth (f32 metres, `+inf` for no return): the same area weights over the **finite** readings
//!   only; an output pixel whose area is at least half no-return is `+inf`, otherwise the weighted
//!   mean of its finite readings. A finite depth is never blended with `+inf`, and a mostly empty
//!   area stays empty.
//! - labels (class ids): **nearest**: the source pixel under the output pixel's centre; ids are
//!   never blended.

/// The area weights of one axis: for each output index, the first source index and the weights
/// of the source pixels from it on (summing to 1).
struct Axis {
    start: Vec<usize>,
    /// `offsets[o]..offsets[o + 1]` indexes `weights` for output `o`.
    offsets: Vec<usize>,
    weights: Vec<f32>,
}

impl Axis {
    fn area(src: usize, dst: usize) -> Axis {
        let scale = src as f64 / dst as f64;
        let mut start = Vec::with_capacity(dst);
        let mut offsets = vec![0];
        let mut weights = Vec::new();
        for o in 0..dst {
            let a = o as f64 * scale;
            let b = ((o + 1) as f64 * scale).min(src as f64);
            let first = (a.floor() as usize).min(src - 1);
            let last = ((b.ceil() as usize).max(first + 1)).min(src);
            let mut ws: Vec<f64> = (first..last)
                .map(|i| (b.min(i as f64 + 1.0) - a.max(i as f64)).max(0.0))
                .collect();
            let sum: f64 = ws.iter().sum();
            if sum <= 0.0 {
                ws = vec![1.0];
            } else {
                ws.iter_mut().for_each(|w| *w /= sum);
            }
            start.push(first);
            weights.extend(ws.iter().map(|&w| w as f32));
            offsets.push(weights.len());
        }
        Axis {
            start,
            offsets,
            weights,
        }
    }

    #[inline]
    fn taps(&self, o: usize) -> (usize, &[f32]) {
        (
            self.start[o],
            &self.weights[self.offsets[o]..self.offsets[o + 1]],
        )
    }
}

/// Area resampling of a packed `sh x sw x C` u8 image to `dh x dw x C`: columns first (each output
/// row a weighted sum of whole source rows, contiguous and vectorised), then rows.
pub fn area_u8<const C: usize>(src: &[u8], sh: usize, sw: usize, dh: usize, dw: usize) -> Vec<u8> {
    debug_assert_eq!(src.len(), sh * sw * C);
    if (sh, sw) == (dh, dw) {
        return src.to_vec();
    }
    let ax = Axis::area(sw, dw);
    let ay = Axis::area(sh, dh);
    let row_len = sw * C;
    let mut col = vec![0f32; row_len];
    let mut dst = vec![0u8; dh * dw * C];
    for o in 0..dh {
        let (s, w) = ay.taps(o);
        col.iter_mut().for_each(|a| *a = 0.0);
        for (k, &wk) in w.iter().enumerate() {
            let row = &src[(s + k) * row_len..(s + k + 1) * row_len];
            for (a, &v) in col.iter_mut().zip(row) {
                *a += wk * f32::from(v);
            }
        }
        let out = &mut dst[o * dw * C..(o + 1) * dw * C];
        for x in 0..dw {
            let (s, w) = ax.taps(x);
            let mut acc = [0f32; C];
            for (k, &wk) in w.iter().enumerate() {
                let px = &col[(s + k) * C..(s + k + 1) * C];
                for c in 0..C {
                    acc[c] += wk * px[c];
                }
            }
            for c in 0..C {
                out[x * C + c] = (acc[c] + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }
    dst
}

/// Depth resampling (module docs): `sh x sw` metres (`+inf` no return) to `dh x dw`.
pub fn area_depth(src: &[f32], sh: usize, sw: usize, dh: usize, dw: usize) -> Vec<f32> {
    debug_assert_eq!(src.len(), sh * sw);
    if (sh, sw) == (dh, dw) {
        return src.to_vec();
    }
    let ax = Axis::area(sw, dw);
    let ay = Axis::area(sh, dh);
    // Per intermediate pixel: sum of weight * depth over finite readings, and their weight.
    let mut sum = vec![0f32; sh * dw];
    let mut cover = vec![0f32; sh * dw];
    for y in 0..sh {
        let row = &src[y * sw..(y + 1) * sw];
        for o in 0..dw {
            let (s, w) = ax.taps(o);
            let (mut acc, mut wt) = (0f32, 0f32);
            for (k, &wk) in w.iter().enumerate() {
                let d = row[s + k];
                if d.is_finite() {
                    acc += wk * d;
                    wt += wk;
                }
            }
            sum[y * dw + o] = acc;
            cover[y * dw + o] = wt;
        }
    }
    let mut dst = vec![f32::INFINITY; dh * dw];
    for o in 0..dh {
        let (s, w) = ay.taps(o);
        for x in 0..dw {
            let (mut acc, mut wt) = (0f32, 0f32);
            for (k, &wk) in w.iter().enumerate() {
                acc += wk * sum[(s + k) * dw + x];
                wt += wk * cover[(s + k) * dw + x];
            }
            if wt >= 0.5 {
                dst[o * dw + x] = (acc / wt).max(0.0);
            }
        }
    }
    dst
}

/// The source index under the centre of each of `dst` output pixels.
fn nearest_axis(src: usize, dst: usize) -> Vec<usize> {
    (0..dst)
        .map(|o| (((o as f64 + 0.5) * src as f64 / dst as f64) as usize).min(src - 1))
        .collect()
}

/// Nearest-neighbour resampling of an `sh x sw` image of ids to `dh x dw`.
pub fn nearest<T: Copy>(src: &[T], sh: usize, sw: usize, dh: usize, dw: usize) -> Vec<T> {
    debug_assert_eq!(src.len(), sh * sw);
    let xs = nearest_axis(sw, dw);
    let ys = nearest_axis(sh, dh);
    let mut out = Vec::with_capacity(dh * dw);
    for &y in &ys {
        let row = &src[y * sw..(y + 1) * sw];
        out.extend(xs.iter().map(|&x| row[x]));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_averages_whole_blocks() {
        // 2x4 gray -> 1x2: each output is the mean of a 2x2 block.
        let src = [0u8, 10, 100, 200, 20, 30, 100, 100];
        assert_eq!(area_u8::<1>(&src, 2, 4, 1, 2), vec![15, 125]);
        // Same size is a copy; a flat image stays flat at any size.
        assert_eq!(area_u8::<1>(&src, 2, 4, 2, 4), src.to_vec());
        let flat = vec![77u8; 48 * 64 * 3];
        assert!(area_u8::<3>(&flat, 48, 64, 66, 200)
            .iter()
            .all(|&v| v == 77));
        assert!(area_u8::<3>(&flat, 48, 64, 7, 13).iter().all(|&v| v == 77));
    }

    #[test]
    fn area_weighs_partial_pixels() {
        // 3 -> 2: output 0 covers pixel 0 and half of pixel 1.
        let src = [0u8, 90, 180];
        let out = area_u8::<1>(&src, 1, 3, 1, 2);
        assert_eq!(out, vec![30, 150]);
    }

    #[test]
    fn depth_never_blends_no_return_with_distance() {
        let inf = f32::INFINITY;
        // Left block: 3 of 4 finite -> their mean; right block: 3 of 4 empty -> +inf.
        let src = [2.0, 4.0, inf, inf, 6.0, inf, 8.0, inf];
        let out = area_depth(&src, 2, 4, 1, 2);
        assert_eq!(out, vec![4.0, inf]);
        // Half empty is still a reading.
        let src = [3.0, inf, 5.0, inf];
        assert_eq!(area_depth(&src, 2, 2, 1, 1), vec![4.0]);
        assert!(area_depth(&[inf; 6], 2, 3, 1, 1)[0].is_infinite());
    }

    #[test]
    fn nearest_picks_centres() {
        let src: Vec<u16> = (0..16).collect();
        assert_eq!(nearest(&src, 4, 4, 2, 2), vec![5, 7, 13, 15]);
        assert_eq!(nearest(&src, 4, 4, 4, 4), src);
        assert_eq!(nearest(&[9u16], 1, 1, 2, 3), vec![9; 6]);
    }
}
