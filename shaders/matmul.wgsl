// Batched, strided, register-blocked matrix multiply:
//   C[b, m, n] = alpha * sum_k A[b, m, k] * B[b, k, n]  (+ bias[n])  (+ C[b, m, n] if accumulate)
// A and B are read through row/column strides, so transposed operands (linear backward) need no
// copy. Each invocation keeps an 8 x 8 block of C in sixteen vec4 registers and reads A and B
// straight from memory: on lavapipe workgroup barriers are costly and registers cheap, and on
// real GPUs the L1 cache serves the reuse within a workgroup. The block is written out by hand
// with constant indices: drivers do not reliably unroll loops over it, and an accumulator
// indexed by a variable lives in memory (measured on lavapipe: 2.3 GFLOP/s looped, 9.5
// unrolled).
// Rows and columns are interleaved across the workgroup (row = base + ly + i * WG_Y) so that
// neighbouring invocations touch neighbouring addresses. Out-of-range rows/columns are clamped
// for loading and skipped for storing, which keeps the inner loop free of branches.
struct Params {
    m: u32,
    n: u32,
    k: u32,
    flags: u32,      // bit 0: add bias[n]; bit 1: accumulate into C
    a_off: u32,
    a_row: u32,      // stride between rows m of A
    a_col: u32,      // stride between columns k of A
    a_batch: u32,
    b_off: u32,
    b_row: u32,      // stride between rows k of B
    b_col: u32,      // stride between columns n of B
    b_batch: u32,
    c_off: u32,
    c_row: u32,
    c_batch: u32,
    bias_off: u32,
    alpha: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<f32>;

// Workgroup shape: 8 x 8 was fastest on lavapipe; other GPUs may prefer others.
override WG_X: u32 = 8u;
override WG_Y: u32 = 8u;
const BLOCK: u32 = 8u; // rows and columns of C per invocation

fn a_row(base: u32, row0: u32, i: u32) -> u32 {
    return base + min(row0 + i * WG_Y, p.m - 1u) * p.a_row;
}

fn b_col(base: u32, col0: u32, j: u32) -> u32 {
    return base + min(col0 + j * WG_X, p.n - 1u) * p.b_col;
}

fn store(c_base: u32, row: u32, col: u32, value: f32) {
    if col >= p.n { return; }
    var v = p.alpha * value;
    if (p.flags & 1u) != 0u { v += bias[p.bias_off + col]; }
    let o = c_base + row * p.c_row + col;
    if (p.flags & 2u) != 0u { v += c[o]; }
    c[o] = v;
}

// Takes the block row by value: indexing `acc` with a variable would force it into memory.
fn store_row(c_base: u32, row: u32, col0: u32, lo: vec4<f32>, hi: vec4<f32>) {
    if row >= p.m { return; }
    for (var j = 0u; j < 4u; j++) {
        store(c_base, row, col0 + j * WG_X, lo[j]);
        store(c_base, row, col0 + (j + 4u) * WG_X, hi[j]);
    }
}

@compute @workgroup_size(WG_X, WG_Y)
fn matmul(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let row0 = wid.y * WG_Y * BLOCK + lid.y;
    let col0 = wid.x * WG_X * BLOCK + lid.x;
    let a_base = p.a_off + wid.z * p.a_batch;
    let b_base = p.b_off + wid.z * p.b_batch;
    let ar0 = a_row(a_base, row0, 0u);
    let ar1 = a_row(a_base, row0, 1u);
    let ar2 = a_row(a_base, row0, 2u);
    let ar3 = a_row(a_base, row0, 3u);
    let ar4 = a_row(a_base, row0, 4u);
    let ar5 = a_row(a_base, row0, 5u);
    let ar6 = a_row(a_base, row0, 6u);
    let ar7 = a_row(a_base, row0, 7u);
    let bc0 = b_col(b_base, col0, 0u);
    let bc1 = b_col(b_base, col0, 1u);
    let bc2 = b_col(b_base, col0, 2u);
    let bc3 = b_col(b_base, col0, 3u);
    let bc4 = b_col(b_base, col0, 4u);
    let bc5 = b_col(b_base, col0, 5u);
    let bc6 = b_col(b_base, col0, 6u);
    let bc7 = b_col(b_base, col0, 7u);
    // acc[2 * i] holds columns 0..3 of block row i, acc[2 * i + 1] columns 4..7.
    var acc: array<vec4<f32>, 16>;
    for (var kk = 0u; kk < p.k; kk++) {
        let ka = kk * p.a_col;
        let kb = kk * p.b_row;
        let lo = vec4<f32>(b[bc0 + kb], b[bc1 + kb], b[bc2 + kb], b[bc3 + kb]);
        let hi = vec4<f32>(b[bc4 + kb], b[bc5 + kb], b[bc6 + kb], b[bc7 + kb]);
        let a0 = vec4<f32>(a[ar0 + ka]);
        let a1 = vec4<f32>(a[ar1 + ka]);
        let a2 = vec4<f32>(a[ar2 + ka]);
        let a3 = vec4<f32>(a[ar3 + ka]);
        let a4 = vec4<f32>(a[ar4 + ka]);
        let a5 = vec4<f32>(a[ar5 + ka]);
        let a6 = vec4<f32>(a[ar6 + ka]);
        let a7 = vec4<f32>(a[ar7 + ka]);
        acc[0] = fma(a0, lo, acc[0]);
        acc[1] = fma(a0, hi, acc[1]);
        acc[2] = fma(a1, lo, acc[2]);
        acc[3] = fma(a1, hi, acc[3]);
        acc[4] = fma(a2, lo, acc[4]);
        acc[5] = fma(a2, hi, acc[5]);
        acc[6] = fma(a3, lo, acc[6]);
        acc[7] = fma(a3, hi, acc[7]);
        acc[8] = fma(a4, lo, acc[8]);
        acc[9] = fma(a4, hi, acc[9]);
        acc[10] = fma(a5, lo, acc[10]);
        acc[11] = fma(a5, hi, acc[11]);
        acc[12] = fma(a6, lo, acc[12]);
        acc[13] = fma(a6, hi, acc[13]);
        acc[14] = fma(a7, lo, acc[14]);
        acc[15] = fma(a7, hi, acc[15]);
    }
    let c_base = p.c_off + wid.z * p.c_batch;
    store_row(c_base, row0 + 0u * WG_Y, col0, acc[0], acc[1]);
    store_row(c_base, row0 + 1u * WG_Y, col0, acc[2], acc[3]);
    store_row(c_base, row0 + 2u * WG_Y, col0, acc[4], acc[5]);
    store_row(c_base, row0 + 3u * WG_Y, col0, acc[6], acc[7]);
    store_row(c_base, row0 + 4u * WG_Y, col0, acc[8], acc[9]);
    store_row(c_base, row0 + 5u * WG_Y, col0, acc[10], acc[11]);
    store_row(c_base, row0 + 6u * WG_Y, col0, acc[12], acc[13]);
    store_row(c_base, row0 + 7u * WG_Y, col0, acc[14], acc[15]);
}
