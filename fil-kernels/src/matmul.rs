//! A thin, strided wrapper over `gemm::gemm` for f32, plus per-thread scratch buffers.

use std::cell::RefCell;

/// A read-only strided matrix view: element `(i, j)` lives at `ptr + i*rs + j*cs`.
#[derive(Clone, Copy)]
pub(crate) struct View {
    pub ptr: *const f32,
    pub rs: isize,
    pub cs: isize,
}

/// `dst[m, n] = lhs[m, k] * rhs[k, n]` (or `+=` when `accumulate`), single-threaded.
///
/// # Safety
/// Every element the views and `dst` (row stride `dst_rs`, column stride 1) address must be valid,
/// and `dst` must not overlap the inputs nor be written by anyone else meanwhile.
#[allow(clippy::too_many_arguments)] // mirrors gemm's own signature
pub(crate) unsafe fn gemm_into(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_rs: usize,
    accumulate: bool,
    lhs: View,
    rhs: View,
) {
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            for i in 0..m {
                std::slice::from_raw_parts_mut(dst.add(i * dst_rs), n).fill(0.0);
            }
        }
        return;
    }
    gemm::gemm(
        m,
        n,
        k,
        dst,
        1,
        dst_rs as isize,
        accumulate,
        lhs.ptr,
        lhs.cs,
        lhs.rs,
        rhs.ptr,
        rhs.cs,
        rhs.rs,
        1.0,
        1.0,
        false,
        false,
        false,
        gemm::Parallelism::None,
    );
}

/// A raw pointer that may cross threads; users guarantee disjoint access.
#[derive(Clone, Copy)]
pub(crate) struct SendPtr(pub *mut f32);
// SAFETY: only used to hand disjoint regions of one buffer to rayon tasks.
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}

impl SendPtr {
    /// The pointer (a method, so closures capture the whole `Send` wrapper, not the raw field).
    pub fn get(self) -> *mut f32 {
        self.0
    }
}

thread_local! {
    static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Runs `f` on a per-thread scratch buffer of `len` floats (contents unspecified), reused across
/// calls so the hot loops do not allocate.
pub(crate) fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut buf) => {
            if buf.len() < len {
                buf.resize(len, 0.0);
            }
            f(&mut buf[..len])
        }
        // Re-entered on this thread (a nested rayon task): fall back to a fresh buffer.
        Err(_) => f(&mut vec![0.0; len]),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strided_products_and_accumulation() {
        // a: 2x3 row-major, b: 3x2 given transposed (b^T row-major 2x3).
        let a = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0];
        let bt = [1.0f32, 0.0, 2.0, 0.0, 1.0, 1.0];
        let mut c = [10.0f32; 4];
        let av = View {
            ptr: a.as_ptr(),
            rs: 3,
            cs: 1,
        };
        let bv = View {
            ptr: bt.as_ptr(),
            rs: 1,
            cs: 3,
        };
        unsafe { gemm_into(2, 2, 3, c.as_mut_ptr(), 2, false, av, bv) };
        assert_eq!(c, [7.0, 5.0, 16.0, 11.0]);
        unsafe { gemm_into(2, 2, 3, c.as_mut_ptr(), 2, true, av, bv) };
        assert_eq!(c, [14.0, 10.0, 32.0, 22.0]);
    }
}
