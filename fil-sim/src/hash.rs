//! Stateless integer hashing for deterministic per-pixel noise.

/// SplitMix64 finaliser: a well-mixed 64-bit hash of `x`.
#[inline]
pub(crate) fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Hash of three values.
#[inline]
pub(crate) fn hash3(a: u64, b: u64, c: u64) -> u64 {
    mix(a ^ mix(b ^ mix(c)))
}

/// Uniform float in [0, 1) from a hash.
#[inline]
pub(crate) fn unit(h: u64) -> f32 {
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Standard normal sample from a hash (Box-Muller on two 24-bit halves).
#[inline]
pub(crate) fn normal(h: u64) -> f32 {
    let u1 = ((h >> 40) as f32 + 1.0) / ((1u64 << 24) as f32 + 1.0);
    let u2 = ((h >> 8) & 0xFF_FFFF) as f32 / (1u64 << 24) as f32;
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// `x.floor() as i64` without the libm call (the baseline x86-64 target has no rounding
/// instruction); the same value for every finite `x`.
#[inline(always)]
fn floor_i64(x: f32) -> i64 {
    let t = x as i64;
    if (t as f32) > x {
        t - 1
    } else {
        t
    }
}

/// Value noise on an integer lattice in [0, 1): cheap texture for surfaces.
#[inline]
pub(crate) fn lattice(seed: u64, x: f32, y: f32) -> f32 {
    unit(hash3(seed, floor_i64(x) as u64, floor_i64(y) as u64))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_floor_matches_floor() {
        for i in -20_000i32..20_000 {
            for x in [i as f32 * 0.37, i as f32 * 0.001 - 0.0004, i as f32] {
                assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
            }
        }
        assert_eq!(floor_i64(-0.0), 0);
        assert_eq!(floor_i64(f32::NAN), f32::NAN.floor() as i64);
    }

    #[test]
    fn unit_and_normal_are_in_range() {
        let mut sum = 0.0f64;
        let mut sq = 0.0f64;
        for i in 0..20_000u64 {
            let u = unit(mix(i));
            assert!((0.0..1.0).contains(&u));
            let n = normal(mix(i + 77)) as f64;
            assert!(n.is_finite());
            sum += n;
            sq += n * n;
        }
        let mean = sum / 20_000.0;
        let var = sq / 20_000.0 - mean * mean;
        assert!(mean.abs() < 0.05, "mean {mean}");
        assert!((var - 1.0).abs() < 0.1, "var {var}");
    }
}
