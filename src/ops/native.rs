//! What the native CPU backend's ops share: its thread pool, inputs borrowed beside an output,
//! one GEMM call, and work split into chunks whose bounds depend on the shapes alone.
//!
//! The native backend runs the same op lists as the reference loops, on all cores: GEMM-shaped
//! ops through the `gemm` crate (one serial call per task; the ops split the work over the
//! batch or over output blocks), the others as chunked loops the compiler vectorises. A result
//! never depends on the thread count: every chunk's bounds are fixed by the shapes, a chunk is
//! summed in one order, and partial results are added in chunk order.

use std::cell::Ref;
use std::ops::Deref;
use std::sync::Arc;

use super::{BufId, CpuMemory, View};
use crate::error::{Error, Result};

/// The variable that sets the native backend's thread count (default: every core).
pub const THREADS_VARIABLE: &str = "AUTOJOIN_THREADS";

/// Elements per chunk of the per-element loops: large enough that a task outweighs its
/// scheduling, small enough that two cores share a 100k-element tensor.
pub(crate) const CHUNK: usize = 16 * 1024;

/// The native backend's threads.
pub struct Threads {
    pub(super) pool: rayon::ThreadPool,
}

impl Threads {
    /// A pool of `count` threads, or of [`THREADS_VARIABLE`]'s where set, else one per core.
    pub fn new(count: Option<usize>) -> Result<Arc<Threads>> {
        let count = match count {
            Some(n) => n,
            None => threads_from_env()?.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
        };
        if count == 0 {
            return Err(Error::invalid("the native CPU backend needs at least one thread"));
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(count)
            .thread_name(|i| format!("autojoin-cpu-{i}"))
            .build()
            .map_err(|e| Error::invalid(format!("could not start {count} CPU threads: {e}")))?;
        Ok(Arc::new(Threads { pool }))
    }

    pub fn count(&self) -> usize {
        self.pool.current_num_threads()
    }

    /// `1 thread`, `2 threads`: how names and notes say the count.
    pub fn describe(&self) -> String {
        let count = self.count();
        format!("{count} thread{}", if count == 1 { "" } else { "s" })
    }
}

/// [`THREADS_VARIABLE`] as a positive count; unset or empty is `None`, anything else an error
/// naming the variable.
pub fn threads_from_env() -> Result<Option<usize>> {
    match std::env::var(THREADS_VARIABLE) {
        Err(std::env::VarError::NotPresent) => Ok(None),
        Ok(v) if v.trim().is_empty() => Ok(None),
        Ok(v) => match v.trim().parse::<usize>() {
            Ok(n) if n > 0 => Ok(Some(n)),
            _ => Err(Error::invalid(format!("{THREADS_VARIABLE}={v:?}: give a number of threads, 1 or more"))),
        },
        Err(e) => Err(Error::invalid(format!("{THREADS_VARIABLE}: {e}"))),
    }
}

/// An op's input: borrowed where it lies in another buffer than the op's output, copied where it
/// shares that buffer (so the output can be borrowed mutably), or made (read through a
/// derivative).
pub(crate) enum Input<'a> {
    Borrowed(Ref<'a, [f32]>, usize, usize),
    Owned(Vec<f32>),
}

impl Deref for Input<'_> {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        match self {
            Input::Borrowed(data, start, len) => &data[*start..*start + *len],
            Input::Owned(v) => v,
        }
    }
}

impl<'a> Input<'a> {
    /// The `len` elements of `view`, for an op that writes into buffer `out`.
    pub(crate) fn read(mem: &'a CpuMemory, view: View, len: usize, out: BufId) -> Input<'a> {
        if view.buf == out {
            Input::Owned(mem.f32(view.buf)[view.offset..view.offset + len].to_vec())
        } else {
            Input::Borrowed(mem.f32(view.buf), view.offset, len)
        }
    }
}

/// `f` of every item, in order: in parallel on the native backend, one after another on the
/// reference. For the per-image ops whose reference is a pure function of one image (the
/// perturbations, the corruptions), so both backends run the same code and agree exactly.
pub(crate) fn map_items<I: Sync, T: Send>(mem: &CpuMemory, items: &[I], f: impl Fn(&I) -> T + Sync + Send) -> Vec<T> {
    use rayon::prelude::*;
    match mem.threads {
        Some(_) => items.par_iter().map(f).collect(),
        None => items.iter().map(f).collect(),
    }
}

/// Run `f(start, chunk)` over `out` in chunks of [`CHUNK`] elements, in parallel.
pub(crate) fn for_chunks(out: &mut [f32], f: impl Fn(usize, &mut [f32]) + Sync) {
    use rayon::prelude::*;
    out.par_chunks_mut(CHUNK).enumerate().for_each(|(i, chunk)| f(i * CHUNK, chunk));
}

/// Row and column strides of a matrix operand, in elements.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Strides {
    pub row: usize,
    pub col: usize,
}

impl Strides {
    pub(crate) fn row_major(cols: usize) -> Strides {
        Strides { row: cols, col: 1 }
    }
    /// The transpose of a row-major matrix whose rows hold `lead` elements: element (r, c) at
    /// `c * lead + r`.
    pub(crate) fn transposed(lead: usize) -> Strides {
        Strides { row: 1, col: lead }
    }
    /// Elements a `[rows, cols]` matrix with these strides reaches from its first.
    fn span(self, rows: usize, cols: usize) -> usize {
        if rows == 0 || cols == 0 { 0 } else { (rows - 1) * self.row + (cols - 1) * self.col + 1 }
    }
}

/// A matrix operand: its elements and their strides.
#[derive(Clone, Copy)]
pub(crate) struct Mat<'a> {
    pub data: &'a [f32],
    pub strides: Strides,
}

/// `c = alpha · a · b`, plus c's old value with `accumulate`, for a `[m, k]`, b `[k, n]` and c
/// `[m, n]` at `c` with strides `c_strides`, on the calling thread. `c` is a raw pointer so that
/// tasks can write disjoint blocks of one matrix; the caller guarantees that the block is in
/// bounds and that no other task touches it.
///
/// # Safety
/// `c` must be valid for writes of `c_strides.span(m, n)` elements that nothing else reads or
/// writes during the call.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn gemm_into(
    m: usize,
    n: usize,
    k: usize,
    a: Mat<'_>,
    b: Mat<'_>,
    c: *mut f32,
    c_strides: Strides,
    alpha: f32,
    accumulate: bool,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(a.strides.span(m, k) <= a.data.len() && b.strides.span(k, n) <= b.data.len(), "GEMM operand overrun");
    if k == 0 {
        if !accumulate {
            for r in 0..m {
                for col in 0..n {
                    // SAFETY: (r, col) is inside the block the caller vouched for.
                    unsafe { *c.add(r * c_strides.row + col * c_strides.col) = 0.0 };
                }
            }
        }
        return;
    }
    let s = |v: usize| v as isize;
    // SAFETY: the operands' spans were checked above, c's is the caller's promise; gemm reads
    // and writes only inside those spans.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c,
            s(c_strides.col),
            s(c_strides.row),
            accumulate,
            a.data.as_ptr(),
            s(a.strides.col),
            s(a.strides.row),
            b.data.as_ptr(),
            s(b.strides.col),
            s(b.strides.row),
            1.0,
            alpha,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

/// `c = alpha · a · b (+ c)` into a row-major slice (one task's whole output).
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_slice(
    m: usize,
    n: usize,
    k: usize,
    a: Mat<'_>,
    b: Mat<'_>,
    c: &mut [f32],
    alpha: f32,
    accumulate: bool,
) {
    assert!(c.len() >= m * n, "GEMM output overrun");
    // SAFETY: c is an exclusive slice of at least m*n elements, row-major with n columns.
    unsafe { gemm_into(m, n, k, a, b, c.as_mut_ptr(), Strides::row_major(n), alpha, accumulate) }
}

/// A pointer tasks share to write disjoint parts of one output.
#[derive(Clone, Copy)]
pub(crate) struct SharedOut(pub *mut f32);

impl SharedOut {
    /// Element `i` of the output (a method, so a closure that calls it captures the whole
    /// shareable value, not its raw pointer).
    pub(crate) fn at(&self, i: usize) -> *mut f32 {
        self.0.wrapping_add(i)
    }
}
// SAFETY: only used by tasks that write disjoint elements (each caller says why).
unsafe impl Send for SharedOut {}
unsafe impl Sync for SharedOut {}
