//! Slice-level convolution kernels on contiguous NCHW data: forward with fused bias + activation,
//! and the backward pass (input, weight and bias gradients, each optional).
//!
//! Every image is first split into its zero-padded stride phases (`lowering`). Then one
//! of two [`Path`]s computes the products: [`Path::Direct`] (AVX-512) runs the implicit-GEMM
//! kernels of `direct` straight on the planes, one image at a time; [`Path::Gemm`] (any
//! CPU) copies patches into a per-thread patch matrix (several small images side by side) and
//! multiplies it with the `gemm` crate. Work is split over images (or, for fewer images than
//! threads, over pixel ranges of one image) with rayon; partial weight gradients are summed in a
//! fixed order, so results do not depend on scheduling.

use crate::direct;
use crate::geometry::ConvGeometry;
use crate::lowering::Lowering;
use crate::matmul::{gemm_into, with_scratch, SendPtr, View};
use crate::simd;
use rayon::prelude::*;
use std::sync::OnceLock;

/// The activation fused after the bias.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Activation {
    /// None: the output is the convolution plus bias.
    #[default]
    Identity,
    /// ELU with alpha = 1.
    Elu,
}

/// Fewest wide pixels worth a task of their own when one image is split across threads.
const MIN_PIXELS_PER_TASK: usize = 64;
/// Patch-matrix columns a GEMM should have at least: images whose outputs are smaller are
/// lowered side by side into one patch matrix (one GEMM for several images).
const TARGET_COLUMNS: usize = 512;
/// Most floats of a patch matrix that batches several images (about 1 MiB, half this CPU's L2).
const BATCHED_COL_FLOATS: usize = 1 << 18;

/// Images lowered together per task: enough for [`TARGET_COLUMNS`] within
/// [`BATCHED_COL_FLOATS`], with a task count that is a multiple of `threads` where the batch
/// allows.
fn images_per_task(l: &Lowering, threads: usize) -> usize {
    let per_image = (l.g.ckk() * l.nq).max(1);
    let wanted = TARGET_COLUMNS
        .div_ceil(l.nq.max(1))
        .min(BATCHED_COL_FLOATS / per_image)
        .max(1);
    let tasks = l.g.n.div_ceil(wanted).next_multiple_of(threads).min(l.g.n);
    l.g.n.div_ceil(tasks.max(1))
}

/// One image's share of a batched patch matrix: wide pixels `q0..q1` of image `img`, in columns
/// starting at `c0`.
#[derive(Clone, Copy)]
struct Segment {
    img: usize,
    q0: usize,
    q1: usize,
    c0: usize,
}

/// Columns (output pixels) of one gemm call of the forward's [`Path::Gemm`].
const GEMM_COLS: usize = 64;

/// Which implementation computes the products of a convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Path {
    /// AVX-512 implicit-GEMM kernels that read the phase planes directly (`direct`).
    Direct,
    /// Patch matrices multiplied by the `gemm` crate (any CPU).
    Gemm,
}

impl Path {
    /// The fastest path this CPU runs: [`Path::Direct`] where AVX-512F is present.
    pub fn best() -> Self {
        if direct::available() {
            Path::Direct
        } else {
            Path::Gemm
        }
    }

    /// `self`, or [`Path::Gemm`] where this CPU cannot run it.
    fn usable(self) -> Self {
        if direct::available() {
            self
        } else {
            Path::Gemm
        }
    }
}

/// A convolution's weights `[o, c, k, k]` (`[o, ckk]`) together with the repacked layouts the
/// kernels read, each made on first use and then shared by every call and thread that uses
/// these weights (e.g. all shards of a batch, forward and backward).
pub struct ConvWeights<'a> {
    w: &'a [f32],
    o: usize,
    ckk: usize,
    blocks: OnceLock<Vec<f32>>,
    lanes: OnceLock<Vec<f32>>,
    igrad: OnceLock<Vec<f32>>,
}

impl<'a> ConvWeights<'a> {
    /// The weights of `o` output channels, `ckk` values each (at least `o * ckk` floats).
    pub fn new(w: &'a [f32], o: usize, ckk: usize) -> Self {
        assert!(w.len() >= o * ckk, "{} weights for {o} x {ckk}", w.len());
        Self {
            w,
            o,
            ckk,
            blocks: OnceLock::new(),
            lanes: OnceLock::new(),
            igrad: OnceLock::new(),
        }
    }

    /// The weights as given.
    fn rows(&self) -> &'a [f32] {
        self.w
    }

    /// Blocks of channels for the forward tiles.
    fn blocks(&self) -> &[f32] {
        self.blocks
            .get_or_init(|| direct::pack_blocks(self.w, self.o, self.ckk))
    }

    /// Channels on the vector lanes, for the channel-lane forward.
    fn lanes(&self) -> &[f32] {
        self.lanes
            .get_or_init(|| direct::pack_lanes(self.w, self.o, self.ckk))
    }

    /// Rows padded for the input-gradient tiles.
    fn igrad(&self) -> &[f32] {
        self.igrad
            .get_or_init(|| direct::pack_igrad(self.w, self.o, self.ckk))
    }

    /// Panics unless these are the weights of `g`.
    fn check(&self, g: &ConvGeometry) {
        assert!(
            self.o == g.o && self.ckk == g.ckk(),
            "weights of {} x {} for a convolution of {} x {}",
            self.o,
            self.ckk,
            g.o,
            g.ckk()
        );
    }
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
    let w = ConvWeights::new(w, g.o, g.ckk());
    conv2d_forward_with(g, x, &w, b, act, Path::best())
}

/// [`conv2d_forward`] with the weights (and their packings) in a [`ConvWeights`], on the chosen
/// [`Path`] (the `gemm` one where the CPU lacks AVX-512).
pub fn conv2d_forward_with(
    g: &ConvGeometry,
    x: &[f32],
    cw: &ConvWeights<'_>,
    b: Option<&[f32]>,
    act: Activation,
    path: Path,
) -> Vec<f32> {
    let path = path.usable();
    cw.check(g);
    let w = cw.rows();
    let (ckk, ohw, chw) = (g.ckk(), g.ohw(), g.c * g.hw());
    assert!(x.len() >= g.n * chw);
    assert!(b.is_none_or(|b| b.len() >= g.o));
    let l = Lowering::new(g);
    let mut out = vec![0.0f32; g.n * g.o * ohw];
    let threads = threads();
    // Either several whole images per task, or (fewer images than threads) parts of one image.
    let (per_task, parts) = if g.n >= threads {
        (images_per_task(&l, threads), 1)
    } else {
        let parts = threads
            .div_ceil(g.n)
            .min(l.nq.div_ceil(MIN_PIXELS_PER_TASK))
            .max(1);
        (1, parts)
    };
    let segments = |t: usize| -> Vec<Segment> {
        if parts > 1 {
            let (img, part) = (t / parts, t % parts);
            let (q0, q1) = (l.nq * part / parts, l.nq * (part + 1) / parts);
            return vec![Segment { img, q0, q1, c0: 0 }];
        }
        let i0 = t * per_task;
        (i0..g.n.min(i0 + per_task))
            .enumerate()
            .map(|(j, img)| Segment {
                img,
                q0: 0,
                q1: l.nq,
                c0: j * l.nq,
            })
            .collect()
    };
    let tasks = if parts > 1 {
        g.n * parts
    } else {
        g.n.div_ceil(per_task)
    };
    let out_ptr = SendPtr(out.as_mut_ptr());
    // Repacked once for a batch; as they are for one image, where packing would cost more.
    // Small outputs of whole images put the channels on the vector lanes instead.
    let lanes = (path == Path::Direct && g.n > 1 && parts == 1 && direct::lanes_pay(&l))
        .then(|| cw.lanes());
    let weights = match path {
        Path::Direct if g.n > 1 && lanes.is_none() => direct::Weights::Packed(cw.blocks()),
        _ => direct::Weights::Rows(w),
    };
    let task = |t: usize| {
        let segs = segments(t);
        if let Some(wt) = &lanes {
            let planes_len = l.planes_len();
            let n_lanes = direct::wgrad_lanes(g.o);
            with_scratch(planes_len + direct::lanes_out_len(&l), |buf| {
                let (planes, yt) = buf.split_at_mut(planes_len);
                for s in &segs {
                    l.fill_planes(&x[s.img * chw..(s.img + 1) * chw], planes);
                    direct::forward_lanes(&l, planes, wt, yt);
                    for oc in 0..g.o {
                        // SAFETY: this task alone writes image s.img's outputs.
                        let dst = unsafe {
                            std::slice::from_raw_parts_mut(
                                out_ptr.get().add((s.img * g.o + oc) * ohw),
                                ohw,
                            )
                        };
                        for (p, d) in dst.iter_mut().enumerate() {
                            *d = yt[p * n_lanes + oc];
                        }
                        epilogue(dst, b.map_or(0.0, |b| b[oc]), act);
                    }
                }
            });
            return;
        }
        if path == Path::Direct {
            // Straight from the planes, one image at a time.
            let most = segs.iter().map(|s| s.q1 - s.q0).max().unwrap_or(0);
            let ld = direct::padded(most);
            let planes_len = l.planes_len();
            with_scratch(planes_len + direct::forward_rows(g.o) * ld, |buf| {
                let (planes, yw) = buf.split_at_mut(planes_len);
                for s in &segs {
                    l.fill_planes(&x[s.img * chw..(s.img + 1) * chw], planes);
                    direct::forward(&l, planes, &weights, s.q0, s.q1, yw, ld);
                    // SAFETY: this task alone writes image s.img's output pixels q0..q1.
                    unsafe { write_outputs(&l, s, yw, ld, 0, out_ptr, b, act) };
                }
            });
            return;
        }
        let cols: usize = segs.iter().map(|s| s.q1 - s.q0).sum();
        if cols == 0 {
            return;
        }
        let planes_len = l.planes_len();
        // The patch matrix in blocks of GEMM_COLS columns, the last one zero-padded: every
        // product is one gemm call of the same shape, so each output's sum runs in the same order
        // however the batch and the threads split the pixels (the gemm crate's blocking follows
        // the shape), and a batch gives each image the bits of that image alone.
        let ld = cols.div_ceil(GEMM_COLS) * GEMM_COLS;
        with_scratch(planes_len + ckk * ld + g.o * ld, |buf| {
            let (planes, rest) = buf.split_at_mut(planes_len);
            let (col, yw) = rest.split_at_mut(ckk * ld);
            for s in &segs {
                l.fill_planes(&x[s.img * chw..(s.img + 1) * chw], planes);
                l.lower(planes, s.q0, s.q1, col, ld, s.c0);
            }
            if ld > cols {
                for row in col.chunks_exact_mut(ld) {
                    row[cols..].fill(0.0);
                }
            }
            let lhs = View {
                ptr: w.as_ptr(),
                rs: ckk as isize,
                cs: 1,
            };
            for c0 in (0..ld).step_by(GEMM_COLS) {
                let rhs = View {
                    // SAFETY: c0 < ld, within the patch matrix's first row.
                    ptr: unsafe { col.as_ptr().add(c0) },
                    rs: ld as isize,
                    cs: 1,
                };
                // SAFETY: yw holds o*ld floats and columns c0..c0+GEMM_COLS of each row are in
                // bounds; the views are in bounds.
                unsafe {
                    gemm_into(
                        g.o,
                        GEMM_COLS,
                        ckk,
                        yw.as_mut_ptr().add(c0),
                        ld,
                        false,
                        lhs,
                        rhs,
                    )
                };
            }
            for s in &segs {
                // SAFETY: this task alone writes image s.img's output pixels q0..q1.
                unsafe { write_outputs(&l, s, yw, ld, s.c0, out_ptr, b, act) };
            }
        });
    };
    run_tasks(tasks, threads, task);
    out
}

thread_local! {
    /// Set inside [`serially`]: this thread's kernel calls split no work.
    static SERIAL: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` with every kernel call it makes on this thread single-threaded, for callers that
/// parallelise themselves (e.g. one shard of a batch per thread through a whole network, which
/// keeps each layer's output in the cache of the core that made it and skips the per-layer
/// hand-overs). Results are the same as with one rayon thread.
pub fn serially<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            SERIAL.with(|s| s.set(self.0));
        }
    }
    let _restore = Restore(SERIAL.with(|s| s.replace(true)));
    f()
}

/// Threads a kernel call may split its work over: rayon's pool, or 1 inside [`serially`].
pub(crate) fn threads() -> usize {
    if SERIAL.with(|s| s.get()) {
        1
    } else {
        rayon::current_num_threads().max(1)
    }
}

/// `f(0), .., f(tasks - 1)` in order of the results, on rayon's pool unless there is one task or
/// one thread.
fn run_tasks<T: Send>(
    tasks: usize,
    threads: usize,
    f: impl Fn(usize) -> T + Sync + Send,
) -> Vec<T> {
    if tasks <= 1 || threads <= 1 {
        (0..tasks).map(f).collect()
    } else {
        (0..tasks).into_par_iter().map(f).collect()
    }
}

/// Writes `act(yw + b)` for segment `s` to the output: `yw` row `oc` (length `ld`) holds the
/// segment's wide pixels from column `c0`; the padding pixels are dropped.
///
/// # Safety
/// `out` must hold `[n, o, oh, ow]` floats, and no one else may write the segment's pixels.
#[allow(clippy::too_many_arguments)]
unsafe fn write_outputs(
    l: &Lowering,
    s: &Segment,
    yw: &[f32],
    ld: usize,
    c0: usize,
    out: SendPtr,
    b: Option<&[f32]>,
    act: Activation,
) {
    let (g, ohw) = (&l.g, l.g.ohw());
    for oc in 0..g.o {
        let src = &yw[oc * ld + c0..oc * ld + c0 + (s.q1 - s.q0)];
        let dst = std::slice::from_raw_parts_mut(out.get().add((s.img * g.o + oc) * ohw), ohw);
        let (mut lo, mut hi) = (ohw, 0);
        for_each_output_run(l, s.q0, s.q1, |q, p, len| {
            dst[p..p + len].copy_from_slice(&src[q - s.q0..q - s.q0 + len]);
            lo = lo.min(p);
            hi = hi.max(p + len);
        });
        // The segment's output pixels are one contiguous run: one epilogue call.
        if lo < hi {
            epilogue(&mut dst[lo..hi], b.map_or(0.0, |b| b[oc]), act);
        }
    }
}

/// `row = act(row + bias)`.
fn epilogue(row: &mut [f32], bias: f32, act: Activation) {
    match act {
        Activation::Elu => simd::bias_elu(row, bias),
        Activation::Identity if bias != 0.0 => simd::bias_add(row, bias),
        Activation::Identity => {}
    }
}

/// The gradient before the activation for the outputs `at`: `gy` itself for the identity, else
/// computed into `scratch` from the ELU outputs `y`.
fn pre_activation_grad<'a>(
    act: Activation,
    gy: &'a [f32],
    y: &[f32],
    at: std::ops::Range<usize>,
    scratch: &'a mut [f32],
) -> &'a [f32] {
    match act {
        Activation::Elu => {
            let out = &mut scratch[..at.len()];
            simd::elu_grad(&gy[at.clone()], &y[at], out);
            out
        }
        Activation::Identity => &gy[at],
    }
}

/// Copies one channel's compact output rows (`ow` wide) into wide rows of `pw`, with zeros on
/// the padding pixels and on the rest of `dst`.
fn spread_row(src: &[f32], ow: usize, pw: usize, dst: &mut [f32]) {
    let rows = src.len() / ow.max(1);
    for (row, s) in dst.chunks_exact_mut(pw).zip(src.chunks_exact(ow)) {
        let (real, pad) = row.split_at_mut(ow);
        real.copy_from_slice(s);
        pad.fill(0.0);
    }
    dst[rows * pw..].fill(0.0);
}

/// Calls `f(q, p, len)` for each run of real output pixels among the wide pixels `q0..q1`: wide
/// pixel `q` is output pixel `p`, and so are the next `len - 1` of each.
fn for_each_output_run(l: &Lowering, q0: usize, q1: usize, mut f: impl FnMut(usize, usize, usize)) {
    let (pw, ow) = (l.pw, l.g.ow);
    let mut q = q0;
    while q < q1 {
        let (y, x) = (q / pw, q % pw);
        let end = q1.min((y + 1) * pw);
        let len = end.min(y * pw + ow).saturating_sub(q);
        if len > 0 {
            f(q, y * ow + x, len);
        }
        q = end;
    }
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

/// A layer's gradients, returned by [`conv2d_backward`] and
/// [`crate::dense::linear_backward`]; `None` where not asked for.
#[derive(Debug, Clone, Default)]
pub struct Grads {
    /// The input's (`[n, c, h, w]` for a convolution).
    pub input: Option<Vec<f32>>,
    /// The weights' (`[o, c, k, k]` for a convolution).
    pub weight: Option<Vec<f32>>,
    /// The bias's (`[o]`).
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
    let w = ConvWeights::new(w, g.o, g.ckk());
    conv2d_backward_with(g, x, &w, y, gy, act, needs, Path::best())
}

/// [`conv2d_backward`] with the weights (and their packings) in a [`ConvWeights`], on the chosen
/// [`Path`] (the `gemm` one where the CPU lacks AVX-512).
#[allow(clippy::too_many_arguments)]
pub fn conv2d_backward_with(
    g: &ConvGeometry,
    x: &[f32],
    cw: &ConvWeights<'_>,
    y: &[f32],
    gy: &[f32],
    act: Activation,
    needs: Needs,
    path: Path,
) -> Grads {
    let path = path.usable();
    cw.check(g);
    let w = cw.rows();
    let (ckk, ohw, chw, oohw) = (g.ckk(), g.ohw(), g.c * g.hw(), g.o * g.ohw());
    assert!(x.len() >= g.n * chw);
    assert!(gy.len() >= g.n * oohw && (act == Activation::Identity || y.len() >= g.n * oohw));
    if !(needs.input || needs.weight || needs.bias) {
        return Grads::default();
    }
    let l = Lowering::new(g);
    let threads = threads();
    let per_chunk = images_per_task(&l, threads);
    let chunks = g.n.div_ceil(per_chunk);
    // A few more groups than threads lets rayon balance when the machine is busy; each group owns
    // a partial weight gradient, summed at the end in group order.
    let groups = chunks.min(2 * threads).max(1);
    let mut dx = if needs.input {
        vec![0.0f32; g.n * chw]
    } else {
        Vec::new()
    };
    let dx_ptr = SendPtr(dx.as_mut_ptr());
    let lower_needed = needs.input || needs.weight;
    let group = |gi: usize| -> (Vec<f32>, Vec<f32>) {
        let (c0, c1) = (chunks * gi / groups, chunks * (gi + 1) / groups);
        let mut dw = vec![0.0f32; if needs.weight { g.o * ckk } else { 0 }];
        let mut db = vec![0.0f32; if needs.bias { g.o } else { 0 }];
        let most = per_chunk.min(g.n) * l.nq;
        let planes_len = if lower_needed { l.planes_len() } else { 0 };
        let col_len = if lower_needed { ckk * most } else { 0 };
        with_scratch(planes_len + col_len + g.o * most + oohw, |buf| {
            let (planes, rest) = buf.split_at_mut(planes_len);
            let (col, gz_buf) = rest.split_at_mut(col_len);
            for chunk in c0..c1 {
                let (i0, i1) = (chunk * per_chunk, g.n.min((chunk + 1) * per_chunk));
                let cols = (i1 - i0) * l.nq;
                // gz[o, wide pixels of each image]: the gradient before the activation, zero on
                // the padding columns (computed per image on the compact layout, then spread).
                let (gz, compact) = gz_buf.split_at_mut(g.o * cols);
                for (j, img) in (i0..i1).enumerate() {
                    let gzi =
                        pre_activation_grad(act, gy, y, img * oohw..(img + 1) * oohw, compact);
                    for oc in 0..g.o {
                        let dst = &mut gz[oc * cols + j * l.nq..oc * cols + (j + 1) * l.nq];
                        spread_row(&gzi[oc * ohw..(oc + 1) * ohw], g.ow, l.pw, dst);
                    }
                }
                if needs.bias {
                    for (oc, d) in db.iter_mut().enumerate() {
                        *d += simd::sum(&gz[oc * cols..(oc + 1) * cols]);
                    }
                }
                let gz_view = View {
                    ptr: gz.as_ptr(),
                    rs: cols as isize,
                    cs: 1,
                };
                if needs.weight {
                    for (j, img) in (i0..i1).enumerate() {
                        l.fill_planes(&x[img * chw..(img + 1) * chw], planes);
                        l.lower(planes, 0, l.nq, col, cols, j * l.nq);
                    }
                    // dW[o, r] += sum_q gz[o, q] * col[r, q]
                    let colt = View {
                        ptr: col.as_ptr(),
                        rs: 1,
                        cs: cols as isize,
                    };
                    let acc = chunk > c0;
                    // SAFETY: dw is this group's own buffer of o*ckk floats.
                    unsafe { gemm_into(g.o, ckk, cols, dw.as_mut_ptr(), ckk, acc, gz_view, colt) };
                }
                if needs.input {
                    // dcol[r, q] = sum_o w[o, r] * gz[o, q], then back onto the planes and dx.
                    let wt = View {
                        ptr: w.as_ptr(),
                        rs: 1,
                        cs: ckk as isize,
                    };
                    // SAFETY: col holds ckk*cols floats.
                    unsafe {
                        gemm_into(ckk, cols, g.o, col.as_mut_ptr(), cols, false, wt, gz_view)
                    };
                    for (j, img) in (i0..i1).enumerate() {
                        planes.fill(0.0);
                        l.lower_adjoint(col, cols, j * l.nq, planes);
                        // SAFETY: this group alone owns image `img` of dx.
                        let dxi = unsafe {
                            std::slice::from_raw_parts_mut(dx_ptr.get().add(img * chw), chw)
                        };
                        l.unfill_planes(planes, dxi);
                    }
                }
            }
        });
        (dw, db)
    };
    let wi = (path == Path::Direct && needs.input).then(|| cw.igrad());
    let groups_direct = g.n.min(2 * threads).max(1);
    // The direct path: one image at a time, straight from (and onto) the planes.
    let group_direct = |gi: usize| -> (Vec<f32>, Vec<f32>) {
        let (i0, i1) = (g.n * gi / groups_direct, g.n * (gi + 1) / groups_direct);
        let (lanes, rows) = (direct::wgrad_lanes(g.o), direct::wgrad_rows(ckk));
        let mut dwt = vec![0.0f32; if needs.weight { rows * lanes } else { 0 }];
        let mut db = vec![0.0f32; if needs.bias { g.o } else { 0 }];
        let ldq = direct::padded(l.nq);
        let planes_len = if lower_needed { l.planes_len() } else { 0 };
        let gzt_len = if needs.weight { l.nq * lanes } else { 0 };
        with_scratch(planes_len + g.o * ldq + gzt_len + oohw, |buf| {
            let (planes, rest) = buf.split_at_mut(planes_len);
            let (gz, rest) = rest.split_at_mut(g.o * ldq);
            let (gzt, compact) = rest.split_at_mut(gzt_len);
            for img in i0..i1 {
                let gzi = pre_activation_grad(act, gy, y, img * oohw..(img + 1) * oohw, compact);
                if wi.is_some() {
                    // gz[o, wide pixel] (rows of ldq), zero on the padding pixels and the tail,
                    // for the input gradient.
                    for oc in 0..g.o {
                        let dst = &mut gz[oc * ldq..(oc + 1) * ldq];
                        spread_row(&gzi[oc * ohw..(oc + 1) * ohw], g.ow, l.pw, dst);
                    }
                }
                if needs.bias {
                    for (oc, d) in db.iter_mut().enumerate() {
                        *d += simd::sum(&gzi[oc * ohw..(oc + 1) * ohw]);
                    }
                }
                if needs.weight {
                    // Pixel-major copy for the weight gradient's channel lanes, written a wide
                    // pixel at a time (its channels, then zeros on the spare lanes); the kernel
                    // reads only the real pixels, so only theirs are written.
                    for (oy, ox) in (0..g.oh).flat_map(|oy| (0..g.ow).map(move |ox| (oy, ox))) {
                        let (p, q) = (oy * g.ow + ox, oy * l.pw + ox);
                        let row = &mut gzt[q * lanes..(q + 1) * lanes];
                        let (real, spare) = row.split_at_mut(g.o);
                        for (oc, d) in real.iter_mut().enumerate() {
                            *d = gzi[oc * ohw + p];
                        }
                        spare.fill(0.0);
                    }
                    l.fill_planes(&x[img * chw..(img + 1) * chw], planes);
                    direct::wgrad(&l, planes, gzt, &mut dwt);
                }
                if let Some(wi) = wi {
                    planes.fill(0.0);
                    direct::igrad(&l, gz, ldq, wi, planes);
                    // SAFETY: this group alone owns image `img` of dx.
                    let dxi =
                        unsafe { std::slice::from_raw_parts_mut(dx_ptr.get().add(img * chw), chw) };
                    l.unfill_planes(planes, dxi);
                }
            }
        });
        let mut dw = vec![0.0f32; if needs.weight { g.o * ckk } else { 0 }];
        for (oc, row) in dw.chunks_exact_mut(ckk.max(1)).enumerate() {
            for (r, d) in row.iter_mut().enumerate() {
                *d = dwt[r * lanes + oc];
            }
        }
        (dw, db)
    };
    let partials = match path {
        Path::Direct => run_tasks(groups_direct, threads, group_direct),
        Path::Gemm => run_tasks(groups, threads, group),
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
