// Conv2d input gradient (and ConvTranspose2d forward) as an implicit GEMM that gathers:
//   dx[b, i, iy, ix] = sum over taps with iy = oy*stride - pad_top + ky (same for x) of
//                      w[o, i, ky, kx] * dy[b, o, oy, ox]
// A tap contributes only when iy + pad_top - ky is a multiple of the stride, so the input
// pixels are split into stride^2 phases by (iy + pad_top) mod stride (grid z): within a phase
// the valid taps are fixed (ky = ry + stride * j), which makes every multiply useful instead of
// wasting 3 in 4 of them at stride 2. Rows = input channels i, columns = the phase's pixels of the
// whole batch, k = (o, jy, jx). in0 = dy, in1 = weight; out = dx. Bias (ConvTranspose2d) is per i.

struct Phase {
    ry: u32,        // (iy + pad_top) mod stride of this phase
    rx: u32,
    first_y: u32,   // first iy of this phase
    first_x: u32,
    count_y: u32,   // pixels of this phase per column / row
    count_x: u32,
    base_y: i32,    // oy of tap j = 0 at the phase's first pixel
    base_x: i32,
    taps_y: u32,    // valid ky per phase: ry, ry + stride, ...
    taps_x: u32,
}
var<private> ph: Phase;

// (first pixel, pixel count, oy of tap 0 at the first pixel, tap count) along one axis.
fn phase_axis(r: u32, pad: i32, size: u32, kernel: u32) -> vec4<i32> {
    let s = i32(cv.stride);
    // (r - pad) mod s, from non-negative operands only: GLSL leaves % of negatives undefined.
    let first = (i32(r) + s - pad % s) % s;
    let count = select(0, (i32(size) - first + s - 1) / s, first < i32(size));
    let base = (first + pad - i32(r)) / s;
    let taps = select(0, (i32(kernel) - i32(r) + s - 1) / s, r < kernel);
    return vec4<i32>(first, count, base, taps);
}

// Row: offset of weight column i. Column: index and position (oy, ox) in dy of tap j = 0.
// k: (o, jy, jx) as a counter, the weight offset of (o, ky, kx) and the dy index offset of tap j.
struct GemmRow { w: u32 }
struct GemmCol { base: i32, ty: i32, tx: i32 }
struct GemmK { tap: vec3<u32>, w: u32, off: i32 }

fn gemm_row(row: u32) -> GemmRow { return GemmRow(cv.in1_off + row * cv.kh * cv.kw); }

fn gemm_col(col: u32) -> GemmCol {
    let per_image = ph.count_y * ph.count_x;
    let b = col / per_image;
    let q = col - b * per_image;
    let qy = q / ph.count_x;
    let ty = ph.base_y + i32(qy);
    let tx = ph.base_x + i32(q - qy * ph.count_x);
    return GemmCol(i32(cv.in0_off + b * cv.co * cv.oh * cv.ow) + ty * i32(cv.ow) + tx, ty, tx);
}

fn tap_k(tap: vec3<u32>) -> GemmK {
    let ky = ph.ry + cv.stride * tap.y;
    let kx = ph.rx + cv.stride * tap.z;
    let off = i32(tap.x * cv.oh * cv.ow) - i32(tap.y * cv.ow + tap.z);
    return GemmK(tap, tap.x * cv.ci * cv.kh * cv.kw + ky * cv.kw + kx, off);
}
fn gemm_k(k: u32) -> GemmK { return tap_k(count_from(k, ph.taps_y, ph.taps_x)); }
fn gemm_k_next(s: GemmK) -> GemmK { return tap_k(count_up(s.tap, ph.taps_y, ph.taps_x)); }

fn gemm_a(r: GemmRow, k: GemmK) -> f32 { return in1_at(r.w + k.w); }
// Taps reach past the edges of dy even without padding, so this load is always checked.
fn gemm_b(c: GemmCol, k: GemmK) -> f32 {
    return load_2d(c.base + k.off, c.ty - i32(k.tap.y), c.tx - i32(k.tap.z), cv.oh, cv.ow);
}

fn gemm_store(row: u32, col: u32, value: f32) {
    let per_image = ph.count_y * ph.count_x;
    let b = col / per_image;
    let q = col - b * per_image;
    let qy = q / ph.count_x;
    let iy = ph.first_y + cv.stride * qy;
    let ix = ph.first_x + cv.stride * (q - qy * ph.count_x);
    store_out(((b * cv.ci + row) * cv.h + iy) * cv.w + ix, row, value);
}

@compute @workgroup_size(WG_X, WG_Y)
fn conv_backward_input(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let ry = wid.z / cv.stride;
    let rx = wid.z % cv.stride;
    let y = phase_axis(ry, cv.pad_top, cv.h, cv.kh);
    let x = phase_axis(rx, cv.pad_left, cv.w, cv.kw);
    ph = Phase(ry, rx, u32(y.x), u32(x.x), u32(y.y), u32(x.y), y.z, x.z, u32(y.w), u32(x.w));
    gemm(cv.ci, cv.n * ph.count_y * ph.count_x, 0u, cv.co * ph.taps_y * ph.taps_x, wid, lid);
}
