//! The semantic camera's weather degradation: flipped blobs and noisy boundaries.

use super::Ctx;
use crate::hash;
use crate::sensing::weather::WeatherKind;
use crate::world::tags;

/// Semantic degradation a perception model would show: flipped blobs and noisy boundaries.
pub(super) fn degrade_semantic(img: &mut [u8], w: usize, h: usize, ctx: &Ctx) {
    let (p_blob, p_edge) = match ctx.kind {
        WeatherKind::Fog => (0.02 * ctx.sev, 0.2 * ctx.sev),
        WeatherKind::Clear => (0.0, 0.0),
        _ => (0.05 * ctx.sev, 0.4 * ctx.sev),
    };
    let src = img.to_vec();
    // Noisy boundaries: take a neighbour's label.
    for j in 1..h {
        for i in 1..w {
            let k = j * w + i;
            let (l, u) = (src[k - 1], src[k - w]);
            if l != src[k] || u != src[k] {
                let hh = hash::hash3(ctx.key ^ 0xB0, i as u64, j as u64);
                if hash::unit(hh) < p_edge {
                    img[k] = if hh & 1 == 0 { l } else { u };
                }
            }
        }
    }
    // Blobs: discs of a wrong label.
    const CONFUSE: [u8; 6] = [
        tags::ROAD,
        tags::SIDEWALK,
        tags::TERRAIN,
        tags::BUILDING,
        tags::VEGETATION,
        tags::UNLABELED,
    ];
    let cell = 6usize;
    for bj in 0..h.div_ceil(cell) {
        for bi in 0..w.div_ceil(cell) {
            let hh = hash::hash3(ctx.key ^ 0xB10B, bi as u64, bj as u64);
            if hash::unit(hh) >= p_blob {
                continue;
            }
            let label = CONFUSE[(hash::mix(hh) % CONFUSE.len() as u64) as usize];
            let r = 1.5 + 2.0 * hash::unit(hash::mix(hh ^ 1));
            let cx = (bi * cell) as f32 + cell as f32 * hash::unit(hash::mix(hh ^ 2));
            let cy = (bj * cell) as f32 + cell as f32 * hash::unit(hash::mix(hh ^ 3));
            let (i0, i1) = ((cx - r).max(0.0) as usize, ((cx + r) as usize + 1).min(w));
            let (j0, j1) = ((cy - r).max(0.0) as usize, ((cy + r) as usize + 1).min(h));
            for j in j0..j1 {
                for i in i0..i1 {
                    let ddx = i as f32 + 0.5 - cx;
                    let ddy = j as f32 + 0.5 - cy;
                    if ddx * ddx + ddy * ddy <= r * r {
                        img[j * w + i] = label;
                    }
                }
            }
        }
    }
}
