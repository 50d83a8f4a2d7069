//! Slice-level convolution kernels on contiguous NCHW data: forward with fused bias + activation,
//! and the backward pass (input, weight and bias gradients, each optional).
//!
//! Lowering: per image, im2col into a per-thread buffer and one GEMM `W[o, c*k*k] x col`. Work is
//! split over images (or, for fewer images than threads, over pixel ranges of one image) with rayon.

use crate::geometry::ConvGeometry;
use crate::im2col::{col2im_add, im2col};
use crate::matmul::{gemm_into, with_scratch, SendPtr, View};
use crate::simd;
use rayon::prelude::*;

/// The activation fused after the bias.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Activation {
    /// None: the output is the convolution plus bias.
    #[default]
    Identity,
    /// ELU with alpha = 1.
    Elu,
}

/// Fewest output pixels worth a task of their own when one image is split across threads.
const MIN_PIXELS_PER_TASK: usize = 64;

/// True when the patch matrix of an image is the image itself (1x1 kernel, stride 1, no padding).
fn lowering_is_identity(g: &ConvGeometry) -> bool {
    g.k == 1 && g.stride == 1 && g.padding == 0
}

/// Forward pass: returns `act(conv(x, w) + b)` as `[n, o, oh, ow]`.
///
/// `x` is `[n, c, h, w]`, `w` is `[o, c, k, k]`, `b` is `[o]`; all contiguous.
pub fn conv2d_forward(
    g: &ConvGeometry,
    x: &[f32],
    w: &[f32],
    b: Option<&[f32]>,
    act: Activation,
) -> Vec<f32> {
    let (ckk, ohw, chw) = (g.ckk(), g.ohw(), g.c * g.hw());
    assert!(x.len() >= g.n * chw && w.len() >= g.o * ckk);
    assert!(b.is_none_or(|b| b.len() >= g.o));
    let mut out = vec![0.0f32; g.n * g.o * ohw];
    let threads = rayon::current_num_threads().max(1);
    let parts = if g.n >= threads {
        1
    } else {
        threads
            .div_ceil(g.n)
            .min(ohw.div_ceil(MIN_PIXELS_PER_TASK))
            .max(1)
    };
    let out_ptr = SendPtr(out.as_mut_ptr());
    let identity = lowering_is_identity(g);
    let tile = |t: usize| {
        let (img, part) = (t / parts, t % parts);
        let (p0, p1) = (ohw * part / parts, ohw * (part + 1) / parts);
        let np = p1 - p0;
        if np == 0 {
            return;
        }
        let xi = &x[img * chw..(img + 1) * chw];
        let scratch = if identity { 0 } else { ckk * np };
        with_scratch(scratch, |col| {
            let rhs = if identity {
                // SAFETY: p0 < ohw = h*w, rows of length h*w.
                View {
                    ptr: unsafe { xi.as_ptr().add(p0) },
                    rs: ohw as isize,
                    cs: 1,
                }
            } else {
                im2col(g, xi, p0, p1, col);
                View {
                    ptr: col.as_ptr(),
                    rs: np as isize,
                    cs: 1,
                }
            };
            let lhs = View {
                ptr: w.as_ptr(),
                rs: ckk as isize,
                cs: 1,
            };
            // SAFETY: this task alone writes out[img, :, p0..p1]; all views are in bounds.
            unsafe {
                let dst = out_ptr.get().add(img * g.o * ohw + p0);
                gemm_into(g.o, np, ckk, dst, ohw, false, lhs, rhs);
                for oc in 0..g.o {
                    let row = std::slice::from_raw_parts_mut(dst.add(oc * ohw), np);
                    let bias = b.map_or(0.0, |b| b[oc]);
                    match act {
                        Activation::Elu => simd::bias_elu(row, bias),
                        Activation::Identity if bias != 0.0 => simd::bias_add(row, bias),
                        Activation::Identity => {}
                    }
                }
            }
        });
    };
    let tasks = g.n * parts;
    if tasks == 1 || threads == 1 {
        (0..tasks).for_each(tile);
    } else {
        (0..tasks).into_par_iter().for_each(tile);
    }
    out
}

/// Which gradients [`conv2d_backward`] should compute.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Needs {
    /// Input gradient.
    pub input: bool,
    /// Weight gradient.
    pub weight: bool,
    /// Bias gradient.
    pub bias: bool,
}

/// Gradients returned by [`conv2d_backward`]; `None` where not asked for.
#[derive(Debug, Clone, Default)]
pub struct Grads {
    /// `[n, c, h, w]`.
    pub input: Option<Vec<f32>>,
    /// `[o, c, k, k]`.
    pub weight: Option<Vec<f32>>,
    /// `[o]`.
    pub bias: Option<Vec<f32>>,
}

/// Backward pass of [`conv2d_forward`]: from the output `y` and its gradient `gy` (both
/// `[n, o, oh, ow]`), the gradients of `x`, `w` and `b` that `needs` asks for.
pub fn conv2d_backward(
    g: &ConvGeometry,
    x: &[f32],
    w: &[f32],
    y: &[f32],
    gy: &[f32],
    act: Activation,
    needs: Needs,
) -> Grads {
    let (ckk, ohw, chw, oohw) = (g.ckk(), g.ohw(), g.c * g.hw(), g.o * g.ohw());
    assert!(x.len() >= g.n * chw && w.len() >= g.o * ckk);
    assert!(gy.len() >= g.n * oohw && (act == Activation::Identity || y.len() >= g.n * oohw));
    if !(needs.input || needs.weight || needs.bias) {
        return Grads::default();
    }
    let threads = rayon::current_num_threads().max(1);
    // A few more groups than threads lets rayon balance when the machine is busy; each group owns a
    // partial weight gradient, summed at the end.
    let groups = g.n.min(2 * threads).max(1);
    let mut dx = if needs.input {
        vec![0.0f32; g.n * chw]
    } else {
        Vec::new()
    };
    let dx_ptr = SendPtr(dx.as_mut_ptr());
    let identity = lowering_is_identity(g);
    let group = |gi: usize| -> (Vec<f32>, Vec<f32>) {
        let (i0, i1) = (g.n * gi / groups, g.n * (gi + 1) / groups);
        let mut dw = vec![0.0f32; if needs.weight { g.o * ckk } else { 0 }];
        let mut db = vec![0.0f32; if needs.bias { g.o } else { 0 }];
        let gz_len = if act == Activation::Elu { oohw } else { 0 };
        let col_len = if identity && !needs.input {
            0
        } else {
            ckk * ohw
        };
        with_scratch(gz_len + col_len, |buf| {
            let (gz_buf, col) = buf.split_at_mut(gz_len);
            for img in i0..i1 {
                let gyi = &gy[img * oohw..(img + 1) * oohw];
                let gz: &[f32] = match act {
                    Activation::Elu => {
                        simd::elu_grad(gyi, &y[img * oohw..(img + 1) * oohw], gz_buf);
                        gz_buf
                    }
                    Activation::Identity => gyi,
                };
                if needs.bias {
                    for (oc, d) in db.iter_mut().enumerate() {
                        *d += simd::sum(&gz[oc * ohw..(oc + 1) * ohw]);
                    }
                }
                let xi = &x[img * chw..(img + 1) * chw];
                let gz_view = View {
                    ptr: gz.as_ptr(),
                    rs: ohw as isize,
                    cs: 1,
                };
                if needs.weight {
                    // dW[o, r] += sum_p gz[o, p] * col[r, p]
                    let colt = if identity {
                        View {
                            ptr: xi.as_ptr(),
                            rs: 1,
                            cs: ohw as isize,
                        }
                    } else {
                        im2col(g, xi, 0, ohw, col);
                        View {
                            ptr: col.as_ptr(),
                            rs: 1,
                            cs: ohw as isize,
                        }
                    };
                    // SAFETY: dw is this group's own buffer of o*ckk floats.
                    unsafe {
                        gemm_into(g.o, ckk, ohw, dw.as_mut_ptr(), ckk, img > i0, gz_view, colt)
                    };
                }
                if needs.input {
                    // dcol[r, p] = sum_o w[o, r] * gz[o, p], then scatter back onto dx.
                    let wt = View {
                        ptr: w.as_ptr(),
                        rs: 1,
                        cs: ckk as isize,
                    };
                    // SAFETY: col holds ckk*ohw floats; this task alone owns image `img` of dx.
                    unsafe {
                        gemm_into(ckk, ohw, g.o, col.as_mut_ptr(), ohw, false, wt, gz_view);
                        let dxi = std::slice::from_raw_parts_mut(dx_ptr.get().add(img * chw), chw);
                        col2im_add(g, col, dxi);
                    }
                }
            }
        });
        (dw, db)
    };
    let partials: Vec<(Vec<f32>, Vec<f32>)> = if groups == 1 || threads == 1 {
        (0..groups).map(group).collect()
    } else {
        (0..groups).into_par_iter().map(group).collect()
    };
    let mut parts = partials.into_iter();
    let (mut dw, mut db) = parts.next().unwrap_or_default();
    for (pw, pb) in parts {
        dw.iter_mut().zip(&pw).for_each(|(a, b)| *a += *b);
        db.iter_mut().zip(&pb).for_each(|(a, b)| *a += *b);
    }
    Grads {
        input: needs.input.then_some(dx),
        weight: needs.weight.then_some(dw),
        bias: needs.bias.then_some(db),
    }
}
