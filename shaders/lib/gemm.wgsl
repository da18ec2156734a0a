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
// With SHORT a block is 4 rows by 8 columns: for a C of 4 rows or fewer (a transposed
// convolution to 3 channels), where 8-row blocks would mostly compute clamped rows only to
// discard them. The override folds the other four rows away.
override SHORT: bool = false;
fn block_rows() -> u32 { return select(BLOCK, BLOCK / 2u, SHORT); }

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
        acc[0] = fma(a0, lo, acc[0]);
        acc[1] = fma(a0, hi, acc[1]);
        acc[2] = fma(a1, lo, acc[2]);
        acc[3] = fma(a1, hi, acc[3]);
        acc[4] = fma(a2, lo, acc[4]);
        acc[5] = fma(a2, hi, acc[5]);
        acc[6] = fma(a3, lo, acc[6]);
        acc[7] = fma(a3, hi, acc[7]);
        if !SHORT {
            let a4 = vec4<f32>(gemm_a(r4, ks));
            let a5 = vec4<f32>(gemm_a(r5, ks));
            let a6 = vec4<f32>(gemm_a(r6, ks));
            let a7 = vec4<f32>(gemm_a(r7, ks));
            acc[8] = fma(a4, lo, acc[8]);
            acc[9] = fma(a4, hi, acc[9]);
            acc[10] = fma(a5, lo, acc[10]);
            acc[11] = fma(a5, hi, acc[11]);
            acc[12] = fma(a6, lo, acc[12]);
            acc[13] = fma(a6, hi, acc[13]);
            acc[14] = fma(a7, lo, acc[14]);
            acc[15] = fma(a7, hi, acc[15]);
        }
        ks = gemm_k_next(ks);
    }
    // acc is passed by value, row by row: indexing it with a variable would force it into memory.
    gemm_store_row(m, n, row0, col0, acc[0], acc[1]);
    gemm_store_row(m, n, row0 + WG_Y, col0, acc[2], acc[3]);
    gemm_store_row(m, n, row0 + 2u * WG_Y, col0, acc[4], acc[5]);
    gemm_store_row(m, n, row0 + 3u * WG_Y, col0, acc[6], acc[7]);
    if SHORT { return; }
    gemm_store_row(m, n, row0 + 4u * WG_Y, col0, acc[8], acc[9]);
    gemm_store_row(m, n, row0 + 5u * WG_Y, col0, acc[10], acc[11]);
    gemm_store_row(m, n, row0 + 6u * WG_Y, col0, acc[12], acc[13]);
    gemm_store_row(m, n, row0 + 7u * WG_Y, col0, acc[14], acc[15]);
}

// First row and column of this invocation's block.
fn gemm_origin(wid: vec3<u32>, lid: vec3<u32>) -> vec2<u32> {
    return vec2<u32>(wid.y * WG_Y * block_rows() + lid.y, wid.x * WG_X * BLOCK + lid.x);
}

// The workgroup-memory variant (TILED = true; the launcher then uses a 16 x 16 workgroup): each
// workgroup computes a 64 x 64 tile of C. Per step of 8 along k, its 256 invocations stage the
// 64 x 8 slice of A and the 8 x 64 slice of B in workgroup memory (each loads 2 + 2 elements
// through the same accessors), then each sums a 4 x 4 register block from there: a discrete GPU
// reads each operand element from memory once per tile instead of once per 8 x 8 block.
override TILED: bool = false;
const TILE: u32 = 64u;       // rows and columns of C per workgroup
const TILE_K: u32 = 8u;      // k per staged slice
const TILE_THREADS: u32 = 16u; // invocations per workgroup side
var<workgroup> tile_a: array<f32, 512>; // [TILE_K][TILE]
var<workgroup> tile_b: array<f32, 512>; // [TILE_K][TILE]

// One staged element: A[row, k] (or B[k, col]) for k < k_end, else 0.
fn tile_a_at(r: GemmRow, k: u32, k_end: u32) -> f32 {
    return select(0.0, gemm_a(r, gemm_k(min(k, k_end - 1u))), k < k_end);
}
fn tile_b_at(c: GemmCol, k: u32, k_end: u32) -> f32 {
    return select(0.0, gemm_b(c, gemm_k(min(k, k_end - 1u))), k < k_end);
}

fn gemm_store_tiled(m: u32, n: u32, row: u32, col0: u32, v: vec4<f32>) {
    if row >= m { return; }
    for (var j = 0u; j < 4u; j++) {
        let col = col0 + j * TILE_THREADS;
        if col < n { gemm_store(row, col, v[j]); }
    }
}

fn gemm_tiled(m: u32, n: u32, k_begin: u32, k_end: u32, wid: vec3<u32>, lid: vec3<u32>) {
    let t = lid.y * TILE_THREADS + lid.x;
    let row0 = wid.y * TILE;
    let col0 = wid.x * TILE;
    // The row of A and the column of B this invocation stages, and its two k offsets.
    let load_row = gemm_row(min(row0 + t % TILE, max(m, 1u) - 1u));
    let load_col = gemm_col(min(col0 + t % TILE, max(n, 1u) - 1u));
    let kk = t / TILE;
    let slot = kk * TILE + t % TILE;
    // Rows lid.y + 16 i and columns lid.x + 16 j of the tile: neighbours read neighbours.
    var acc: array<vec4<f32>, 4>;
    let steps = workgroupUniformLoad(&tile_steps);
    for (var s = 0u; s < steps; s++) {
        let k0 = k_begin + s * TILE_K;
        tile_a[slot] = tile_a_at(load_row, k0 + kk, k_end);
        tile_a[slot + 4u * TILE] = tile_a_at(load_row, k0 + kk + 4u, k_end);
        tile_b[slot] = tile_b_at(load_col, k0 + kk, k_end);
        tile_b[slot + 4u * TILE] = tile_b_at(load_col, k0 + kk + 4u, k_end);
        workgroupBarrier();
        for (var j = 0u; j < TILE_K; j++) {
            let a = j * TILE + lid.y;
            let b = j * TILE + lid.x;
            let bv = vec4<f32>(tile_b[b], tile_b[b + 16u], tile_b[b + 32u], tile_b[b + 48u]);
            acc[0] = fma(vec4<f32>(tile_a[a]), bv, acc[0]);
            acc[1] = fma(vec4<f32>(tile_a[a + 16u]), bv, acc[1]);
            acc[2] = fma(vec4<f32>(tile_a[a + 32u]), bv, acc[2]);
            acc[3] = fma(vec4<f32>(tile_a[a + 48u]), bv, acc[3]);
        }
        workgroupBarrier();
    }
    gemm_store_tiled(m, n, row0 + lid.y, col0 + lid.x, acc[0]);
    gemm_store_tiled(m, n, row0 + lid.y + 16u, col0 + lid.x, acc[1]);
    gemm_store_tiled(m, n, row0 + lid.y + 32u, col0 + lid.x, acc[2]);
    gemm_store_tiled(m, n, row0 + lid.y + 48u, col0 + lid.x, acc[3]);
}

// Steps of TILE_K the workgroup takes, shared through workgroup memory so that the loop around
// the barriers is uniform by construction (a function's arguments are not, to the validator).
var<workgroup> tile_steps: u32;

// C[row, col] over k in [k_begin, k_end) for this invocation's share of the grid, by whichever
// variant the pipeline was made with.
fn gemm(m: u32, n: u32, k_begin: u32, k_end: u32, wid: vec3<u32>, lid: vec3<u32>) {
    if TILED {
        if lid.x == 0u && lid.y == 0u { tile_steps = (max(k_end, k_begin) - k_begin + TILE_K - 1u) / TILE_K; }
        gemm_tiled(m, n, k_begin, k_end, wid, lid);
    } else {
        let origin = gemm_origin(wid, lid);
        gemm_block(m, n, origin.x, origin.y, k_begin, k_end);
    }
}
