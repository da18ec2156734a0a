// Register-blocked GEMM core shared by matmul and the convolutions (implicit GEMM).
//
// Each invocation computes an 8 x 8 block of C = A @ B in sixteen vec4 registers, reading A and B
// through accessors the including kernel defines, so a convolution gathers its operands on the
// fly instead of materialising im2col. The block is written out by hand with constant indices:
// drivers do not reliably unroll loops over it, and an accumulator indexed by a variable lives
// in memory (lavapipe: 2.3 GFLOP/s looped, 9.5 unrolled). Rows and columns are interleaved
// across the workgroup (row = row0 + i * WG_Y) so that neighbouring invocations touch
// neighbouring addresses. Out-of-range rows/columns are clamped for loading and skipped for
// storing, which keeps the k loop free of branches.
//
// The including kernel defines `override WG_X, WG_Y` and:
//   struct GemmRow; fn gemm_row(row: u32) -> GemmRow   per-row state, hoisted out of the k loop
//   struct GemmCol; fn gemm_col(col: u32) -> GemmCol   per-column state
//   struct GemmK;   fn gemm_k(k: u32) -> GemmK         per-k state, shared by the whole block
//                   fn gemm_k_next(s: GemmK) -> GemmK  the state of k + 1 from that of k, without
//                   divisions: SIMD drivers such as lavapipe run integer division per lane, and in
//                   the k loop it cost more than the 64 multiply-adds it feeds
//   fn gemm_a(r: GemmRow, k: GemmK) -> f32             A[row, k]
//   fn gemm_b(c: GemmCol, k: GemmK) -> f32             B[k, col]
//   fn gemm_store(row: u32, col: u32, value: f32)      called for row < m, col < n only

const BLOCK: u32 = 8u; // rows and columns of C per invocation

fn gemm_store_row(m: u32, n: u32, row: u32, col0: u32, lo: vec4<f32>, hi: vec4<f32>) {
    if row >= m { return; }
    for (var j = 0u; j < 4u; j++) {
        let c_lo = col0 + j * WG_X;
        let c_hi = col0 + (j + 4u) * WG_X;
        if c_lo < n { gemm_store(row, c_lo, lo[j]); }
        if c_hi < n { gemm_store(row, c_hi, hi[j]); }
    }
}

// The block of C whose first row is row0 and first column col0, summed over k in [k_begin, k_end).
fn gemm_block(m: u32, n: u32, row0: u32, col0: u32, k_begin: u32, k_end: u32) {
    if m == 0u || n == 0u { return; }
    let r0 = gemm_row(min(row0, m - 1u));
    let r1 = gemm_row(min(row0 + WG_Y, m - 1u));
    let r2 = gemm_row(min(row0 + 2u * WG_Y, m - 1u));
    let r3 = gemm_row(min(row0 + 3u * WG_Y, m - 1u));
    let r4 = gemm_row(min(row0 + 4u * WG_Y, m - 1u));
    let r5 = gemm_row(min(row0 + 5u * WG_Y, m - 1u));
    let r6 = gemm_row(min(row0 + 6u * WG_Y, m - 1u));
    let r7 = gemm_row(min(row0 + 7u * WG_Y, m - 1u));
    let c0 = gemm_col(min(col0, n - 1u));
    let c1 = gemm_col(min(col0 + WG_X, n - 1u));
    let c2 = gemm_col(min(col0 + 2u * WG_X, n - 1u));
    let c3 = gemm_col(min(col0 + 3u * WG_X, n - 1u));
    let c4 = gemm_col(min(col0 + 4u * WG_X, n - 1u));
    let c5 = gemm_col(min(col0 + 5u * WG_X, n - 1u));
    let c6 = gemm_col(min(col0 + 6u * WG_X, n - 1u));
    let c7 = gemm_col(min(col0 + 7u * WG_X, n - 1u));
    // acc[2i] holds columns 0..3 of block row i, acc[2i + 1] columns 4..7.
    var acc: array<vec4<f32>, 16>;
    var ks = gemm_k(k_begin);
    for (var k = k_begin; k < k_end; k++) {
        let lo = vec4<f32>(gemm_b(c0, ks), gemm_b(c1, ks), gemm_b(c2, ks), gemm_b(c3, ks));
        let hi = vec4<f32>(gemm_b(c4, ks), gemm_b(c5, ks), gemm_b(c6, ks), gemm_b(c7, ks));
        let a0 = vec4<f32>(gemm_a(r0, ks));
        let a1 = vec4<f32>(gemm_a(r1, ks));
        let a2 = vec4<f32>(gemm_a(r2, ks));
        let a3 = vec4<f32>(gemm_a(r3, ks));
        let a4 = vec4<f32>(gemm_a(r4, ks));
        let a5 = vec4<f32>(gemm_a(r5, ks));
        let a6 = vec4<f32>(gemm_a(r6, ks));
        let a7 = vec4<f32>(gemm_a(r7, ks));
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
        ks = gemm_k_next(ks);
    }
    // acc is passed by value, row by row: indexing it with a variable would force it into memory.
    gemm_store_row(m, n, row0, col0, acc[0], acc[1]);
    gemm_store_row(m, n, row0 + WG_Y, col0, acc[2], acc[3]);
    gemm_store_row(m, n, row0 + 2u * WG_Y, col0, acc[4], acc[5]);
    gemm_store_row(m, n, row0 + 3u * WG_Y, col0, acc[6], acc[7]);
    gemm_store_row(m, n, row0 + 4u * WG_Y, col0, acc[8], acc[9]);
    gemm_store_row(m, n, row0 + 5u * WG_Y, col0, acc[10], acc[11]);
    gemm_store_row(m, n, row0 + 6u * WG_Y, col0, acc[12], acc[13]);
    gemm_store_row(m, n, row0 + 7u * WG_Y, col0, acc[14], acc[15]);
}

// First row and column of this invocation's block.
fn gemm_origin(wid: vec3<u32>, lid: vec3<u32>) -> vec2<u32> {
    return vec2<u32>(wid.y * WG_Y * BLOCK + lid.y, wid.x * WG_X * BLOCK + lid.x);
}
