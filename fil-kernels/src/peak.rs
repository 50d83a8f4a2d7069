//! The machine's fused multiply-add peak: what no kernel can beat, to set measured throughput
//! against.
//!
//! Each thread runs [`CHAINS`] independent FMA chains held in vector registers (no memory
//! traffic, enough chains to cover the FMA latency), for about the time asked; the figure is the
//! floating-point operations of all threads (2 per lane of each FMA) over the wall time.

use std::sync::Barrier;
use std::time::Instant;

/// Independent accumulator chains per thread: more than the FMA latency (4 cycles) times the
/// FMAs a core issues per cycle (2), so every issue slot can be filled.
const CHAINS: usize = 12;
/// FMA rounds between two looks at the clock.
const ROUNDS: u64 = 1 << 16;

/// Floating-point operations per second that `threads` threads reach with nothing but f32 FMAs
/// in registers, at the widest vectors the kernels use on this CPU (AVX-512, else AVX2), over
/// about `seconds` (at least one round of [`ROUNDS`]). `None` where the CPU has neither.
pub fn fma_peak_flops(threads: usize, seconds: f64) -> Option<f64> {
    let lanes = match crate::simd::level() {
        crate::simd::Level::V4 => 16,
        crate::simd::Level::V3 => 8,
        crate::simd::Level::Base => return None,
    };
    let threads = threads.max(1);
    let start = Barrier::new(threads);
    let (rounds, wall) = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    start.wait();
                    let t0 = Instant::now();
                    let mut rounds = 0u64;
                    let mut sink = 0.0f32;
                    while rounds == 0 || t0.elapsed().as_secs_f64() < seconds {
                        sink += fma_rounds(lanes, ROUNDS);
                        rounds += ROUNDS;
                    }
                    std::hint::black_box(sink);
                    (rounds, t0.elapsed().as_secs_f64())
                })
            })
            .collect();
        handles
            .into_iter()
            .filter_map(|h| h.join().ok())
            .fold((0u64, 0.0f64), |(r, w), (rt, wt)| (r + rt, w.max(wt)))
    });
    let flops = rounds as f64 * (CHAINS * lanes * 2) as f64;
    (wall > 0.0).then(|| flops / wall)
}

/// `rounds` rounds of [`CHAINS`] FMAs at `lanes` lanes; returns a sum of the chains so the work
/// is not optimised away.
fn fma_rounds(lanes: usize, rounds: u64) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: `lanes` came from the detected level, which guarantees these features.
        unsafe {
            if lanes == 16 {
                return fma_rounds_avx512(rounds);
            }
            return fma_rounds_avx2(rounds);
        }
    }
    #[allow(unreachable_code)]
    {
        let _ = (lanes, rounds);
        0.0
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn fma_rounds_avx512(rounds: u64) -> f32 {
    use std::arch::x86_64::*;
    let b = _mm512_set1_ps(0.999_999);
    let c = _mm512_set1_ps(1e-7);
    let mut acc: [__m512; CHAINS] = std::array::from_fn(|i| _mm512_set1_ps(i as f32));
    for _ in 0..rounds {
        for a in acc.iter_mut() {
            *a = _mm512_fmadd_ps(*a, b, c);
        }
    }
    acc.iter().map(|&a| _mm512_reduce_add_ps(a)).sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_rounds_avx2(rounds: u64) -> f32 {
    use std::arch::x86_64::*;
    let b = _mm256_set1_ps(0.999_999);
    let c = _mm256_set1_ps(1e-7);
    let mut acc: [__m256; CHAINS] = std::array::from_fn(|i| _mm256_set1_ps(i as f32));
    for _ in 0..rounds {
        for a in acc.iter_mut() {
            *a = _mm256_fmadd_ps(*a, b, c);
        }
    }
    let mut out = [0.0f32; 8];
    let mut sum = 0.0;
    for a in acc {
        _mm256_storeu_ps(out.as_mut_ptr(), a);
        sum += out.iter().sum::<f32>();
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_peak_is_positive_where_there_are_vectors() {
        match crate::simd::level() {
            crate::simd::Level::Base => assert!(fma_peak_flops(1, 0.0).is_none()),
            _ => {
                let one = fma_peak_flops(1, 0.0).unwrap();
                assert!(one.is_finite() && one > 0.0, "{one}");
            }
        }
    }

    #[test]
    fn the_chains_compute_what_they_say() {
        if crate::simd::level() == crate::simd::Level::Base {
            return;
        }
        let lanes = if crate::simd::level() == crate::simd::Level::V4 {
            16
        } else {
            8
        };
        // One round: chain i becomes i * b + c on every lane.
        let want: f32 = (0..CHAINS)
            .map(|i| (i as f32).mul_add(0.999_999, 1e-7) * lanes as f32)
            .sum();
        let got = fma_rounds(lanes, 1);
        assert!(
            (got - want).abs() <= 1e-4 * want.abs(),
            "{got} against {want}"
        );
    }
}
