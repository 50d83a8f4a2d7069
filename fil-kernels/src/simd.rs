//! Element-wise loops (bias, ELU and their gradients, the lowering's copies), compiled three times (AVX-512, AVX2+FMA,
//! baseline) and picked at run time from the CPU's features.

/// `exp(x) - 1` for `x <= 0`, vectorisable (no calls, no branches); absolute error below 2e-7.
#[inline(always)]
fn expm1_neg(x: f32) -> f32 {
    // exp(x) = 2^n * exp(r), n = round(x / ln2), r = x - n*ln2 in [-ln2/2, ln2/2].
    let x = x.max(-87.0);
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer.
    let t = x * LOG2E + MAGIC;
    let n = t - MAGIC;
    let r = x - n * LN2_HI - n * LN2_LO;
    // exp(r) - 1 = r + r^2/2 + ... (degree 7 Taylor, |r| <= 0.347: error < 1e-8 relative).
    let p = 1.0 / 5040.0;
    let p = p * r + 1.0 / 720.0;
    let p = p * r + 1.0 / 120.0;
    let p = p * r + 1.0 / 24.0;
    let p = p * r + 1.0 / 6.0;
    let p = p * r + 0.5;
    let em1_r = (p * r) * r + r;
    // 2^n as float bits: (n + 127) << 23, n in [-126, 0].
    let two_n = f32::from_bits(
        ((t.to_bits() as i32)
            .wrapping_sub(MAGIC.to_bits() as i32)
            .wrapping_add(127)
            << 23) as u32,
    );
    // exp(x) - 1 = 2^n (exp(r) - 1) + (2^n - 1): exact near zero where n = 0.
    two_n * em1_r + (two_n - 1.0)
}

/// ELU with alpha = 1.
#[inline(always)]
fn elu1(z: f32) -> f32 {
    let e = expm1_neg(z.min(0.0));
    if z > 0.0 {
        z
    } else {
        e
    }
}

#[inline(always)]
fn bias_elu_generic(row: &mut [f32], b: f32) {
    for v in row {
        *v = elu1(*v + b);
    }
}

#[inline(always)]
fn bias_generic(row: &mut [f32], b: f32) {
    for v in row {
        *v += b;
    }
}

#[inline(always)]
fn elu_grad_generic(g: &[f32], y: &[f32], out: &mut [f32]) {
    for ((o, &g), &y) in out.iter_mut().zip(g).zip(y) {
        // d elu / dz = 1 for z > 0, exp(z) = y + 1 otherwise; y > 0 exactly when z > 0.
        *o = if y > 0.0 { g } else { g * (y + 1.0) };
    }
}

#[inline(always)]
fn sum_generic(v: &[f32]) -> f32 {
    // Eight independent partial sums let the compiler vectorise the reduction.
    let mut acc = [0.0f32; 16];
    let chunks = v.chunks_exact(16);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, x) in acc.iter_mut().zip(c) {
            *a += *x;
        }
    }
    acc.iter().sum::<f32>() + rest.iter().sum::<f32>()
}

#[inline(always)]
fn split2_generic(src: &[f32], even: &mut [f32], odd: &mut [f32]) {
    for ((e, o), pair) in even.iter_mut().zip(odd.iter_mut()).zip(src.chunks_exact(2)) {
        *e = pair[0];
        *o = pair[1];
    }
}

#[inline(always)]
fn interleave2_generic(even: &[f32], odd: &[f32], dst: &mut [f32]) {
    for ((pair, &e), &o) in dst.chunks_exact_mut(2).zip(even).zip(odd) {
        pair[0] = e;
        pair[1] = o;
    }
}

#[inline(always)]
fn add_assign_generic(dst: &mut [f32], src: &[f32]) {
    for (d, v) in dst.iter_mut().zip(src) {
        *d += *v;
    }
}

/// The constants of one Adam update (see [`adam_update`]), all in f32 as applied.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamStep {
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Added to the root of the second moment.
    pub eps: f32,
    /// `1 / (1 - beta1^t)`.
    pub scale_m: f32,
    /// `1 / (1 - beta2^t)`.
    pub scale_v: f32,
    /// L2 coefficient: `l2 * theta` is added to the gradient.
    pub l2: f32,
}

#[inline(always)]
fn adam_update_generic(theta: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: AdamStep) {
    let (d1, d2) = (1.0 - c.beta1, 1.0 - c.beta2);
    for (((t, &g), m), v) in theta.iter_mut().zip(g).zip(m).zip(v) {
        let g = if c.l2 != 0.0 { g + c.l2 * *t } else { g };
        *m = *m * c.beta1 + g * d1;
        *v = *v * c.beta2 + g * g * d2;
        let step = (*m * c.scale_m) / ((*v * c.scale_v).sqrt() + c.eps);
        *t -= step * c.lr;
    }
}

#[inline(always)]
fn sum_squares_generic(v: &[f32]) -> f64 {
    // Eight independent f64 partial sums in a fixed order, so the compiler can vectorise.
    let mut acc = [0.0f64; 8];
    let chunks = v.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, &x) in acc.iter_mut().zip(c) {
            *a += (x as f64) * (x as f64);
        }
    }
    acc.iter().sum::<f64>() + rest.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>()
}

/// Defines `fn name(args)` that runs the `#[inline(always)]` function `generic` compiled for the
/// best [`Level`] of this CPU. The same source in each, so every level gives the same results
/// (Rust does not contract `a * b + c` into an FMA).
macro_rules! dispatch {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),*) $(-> $ret:ty)? => $generic:ident) => {
        $(#[$m])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,avx2,fma")]
                unsafe fn v4($($arg: $ty),*) $(-> $ret)? { $generic($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn v3($($arg: $ty),*) $(-> $ret)? { $generic($($arg),*) }
                match $crate::simd::level() {
                    // SAFETY: the features were detected on this CPU.
                    $crate::simd::Level::V4 => return unsafe { v4($($arg),*) },
                    $crate::simd::Level::V3 => return unsafe { v3($($arg),*) },
                    $crate::simd::Level::Base => {}
                }
            }
            $generic($($arg),*)
        }
    };
}
/// The same loop compiled for each [`Level`], picked at run time (for other modules' loops).
pub(crate) use dispatch;

/// The vector instruction level the kernels use on this CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// AVX-512 (F, BW, DQ, VL) with FMA.
    V4,
    /// AVX2 with FMA.
    V3,
    /// Whatever the compilation target guarantees.
    Base,
}

/// Detects (once) which vector level this CPU supports.
pub fn level() -> Level {
    use std::sync::OnceLock;
    static LEVEL: OnceLock<Level> = OnceLock::new();
    *LEVEL.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            if is_x86_feature_detected!("avx512f")
                && is_x86_feature_detected!("avx512bw")
                && is_x86_feature_detected!("avx512dq")
                && is_x86_feature_detected!("avx512vl")
                && is_x86_feature_detected!("fma")
            {
                return Level::V4;
            }
            if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                return Level::V3;
            }
        }
        Level::Base
    })
}

dispatch!(
    /// `row[i] = elu(row[i] + b)` (alpha = 1).
    pub fn bias_elu(row: &mut [f32], b: f32) => bias_elu_generic
);
dispatch!(
    /// `row[i] += b`.
    pub fn bias_add(row: &mut [f32], b: f32) => bias_generic
);
dispatch!(
    /// `out[i] = g[i] * elu'(z[i])`, with the derivative read from the ELU output `y`.
    pub fn elu_grad(g: &[f32], y: &[f32], out: &mut [f32]) => elu_grad_generic
);
dispatch!(
    /// `even[i] = src[2i]`, `odd[i] = src[2i + 1]` for `i` below the shortest of the three.
    pub fn split2(src: &[f32], even: &mut [f32], odd: &mut [f32]) => split2_generic
);
dispatch!(
    /// `dst[2i] = even[i]`, `dst[2i + 1] = odd[i]` for `i` below the shortest of the three.
    pub fn interleave2(even: &[f32], odd: &[f32], dst: &mut [f32]) => interleave2_generic
);
dispatch!(
    /// `dst[i] += src[i]`.
    pub fn add_assign(dst: &mut [f32], src: &[f32]) => add_assign_generic
);
dispatch!(
    /// One Adam step on a parameter slice: with `g + l2 theta` as the gradient,
    /// `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
    /// `theta -= lr (m scale_m) / (sqrt(v scale_v) + eps)`, element by element (so any split of
    /// the slices gives the same result).
    pub fn adam_update(theta: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: AdamStep) => adam_update_generic
);
dispatch!(
    /// Sum of squares of a slice, in f64.
    pub fn sum_squares(v: &[f32]) -> f64 => sum_squares_generic
);
dispatch!(
    /// Sum of a slice.
    pub fn sum(v: &[f32]) -> f32 => sum_generic
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn elu_matches_libm() {
        let mut worst = 0.0f32;
        let xs: Vec<f32> = (-20000..=2000)
            .map(|i| i as f32 * 1e-3)
            .chain([-100.0, -87.5, -1e-8, 0.0, 1e-8])
            .collect();
        let mut v = xs.clone();
        bias_elu(&mut v, 0.0);
        for (&x, &y) in xs.iter().zip(&v) {
            let want = if x > 0.0 {
                x as f64
            } else {
                (x as f64).exp_m1()
            };
            worst = worst.max(((y as f64 - want).abs() / want.abs().max(1e-3)) as f32);
        }
        assert!(worst < 1e-6, "worst relative error {worst}");
        let mut v = vec![1.0, -1.0];
        bias_elu(&mut v, 0.5);
        assert_eq!(v[0], 1.5);
        assert!((v[1] - (-0.5f32).exp_m1()).abs() < 1e-7);
    }

    #[test]
    fn elu_grad_uses_the_output() {
        let z = [-2.0f32, -0.1, 0.0, 0.3, 4.0];
        let mut y = z;
        bias_elu(&mut y, 0.0);
        let g = [1.0, 2.0, 3.0, 4.0, 5.0];
        let mut out = [0.0; 5];
        elu_grad(&g, &y, &mut out);
        for i in 0..5 {
            let d = if z[i] > 0.0 { 1.0 } else { z[i].exp() };
            assert!((out[i] - g[i] * d).abs() < 1e-6);
        }
    }

    #[test]
    fn split_and_interleave_are_inverse() {
        let src: Vec<f32> = (0..21).map(|i| i as f32).collect();
        let (mut e, mut o) = (vec![0.0; 10], vec![0.0; 10]);
        split2(&src, &mut e, &mut o);
        assert_eq!(e, (0..10).map(|i| (2 * i) as f32).collect::<Vec<_>>());
        assert_eq!(o, (0..10).map(|i| (2 * i + 1) as f32).collect::<Vec<_>>());
        let mut back = vec![-1.0; 21];
        interleave2(&e, &o, &mut back);
        assert_eq!(&back[..20], &src[..20]);
        assert_eq!(back[20], -1.0);
        let mut d = vec![1.0; 19];
        add_assign(&mut d, &src[..19]);
        assert_eq!(d, (0..19).map(|i| i as f32 + 1.0).collect::<Vec<_>>());
    }

    #[test]
    fn sum_handles_remainders() {
        let v: Vec<f32> = (0..37).map(|i| i as f32).collect();
        assert_eq!(sum(&v), 666.0);
        assert_eq!(sum(&[]), 0.0);
    }

    #[test]
    fn adam_update_is_the_scalar_formula() {
        let c = AdamStep {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            scale_m: 1.0 / (1.0 - 0.9f32.powi(3)),
            scale_v: 1.0 / (1.0 - 0.999f32.powi(3)),
            l2: 0.01,
        };
        let n = 53;
        let theta: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
        let g: Vec<f32> = (0..n).map(|i| (i as f32 * 0.91).cos()).collect();
        let m0: Vec<f32> = (0..n).map(|i| i as f32 * 1e-3).collect();
        let v0: Vec<f32> = (0..n).map(|i| i as f32 * 1e-5).collect();
        let (mut t, mut m, mut v) = (theta.clone(), m0.clone(), v0.clone());
        adam_update(&mut t, &g, &mut m, &mut v, c);
        for i in 0..n {
            let gi = g[i] + c.l2 * theta[i];
            let mi = m0[i] * c.beta1 + gi * (1.0 - c.beta1);
            let vi = v0[i] * c.beta2 + gi * gi * (1.0 - c.beta2);
            let ti = theta[i] - (mi * c.scale_m) / ((vi * c.scale_v).sqrt() + c.eps) * c.lr;
            // Bit for bit: the vector code does the same IEEE operations in the same order.
            assert_eq!((t[i], m[i], v[i]), (ti, mi, vi), "element {i}");
        }
    }

    #[test]
    fn sum_of_squares_in_f64() {
        let v: Vec<f32> = (0..37).map(|i| i as f32 - 10.0).collect();
        let want: f64 = v.iter().map(|&x| (x as f64).powi(2)).sum();
        assert_eq!(sum_squares(&v), want);
        assert_eq!(sum_squares(&[]), 0.0);
    }
}
