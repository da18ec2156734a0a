// Geometry and bindings shared by the three convolution kernels. A convolution maps x
// [n, ci, h, w] to y [n, co, oh, ow] with weight [co, ci, kh, kw]:
//   y[b, o, oy, ox] = sum_{i, ky, kx} w[o, i, ky, kx] * x[b, i, oy*stride - pad_top + ky, ox*stride - pad_left + kx]
// (zero outside x). A transposed convolution is this map run backwards, so the same three
// kernels serve ConvTranspose2d with the roles of x and y swapped.
struct Conv {
    n: u32,
    ci: u32,
    h: u32,
    w: u32,
    co: u32,
    kh: u32,
    kw: u32,
    stride: u32,
    pad_top: i32,
    pad_left: i32,
    oh: u32,
    ow: u32,
    in0_off: u32,
    in1_off: u32,
    bias_off: u32,
    out_off: u32,
    flags: u32,     // bit 0: add bias; bit 1: accumulate into out
    k_split: u32,   // weight gradient: reduction terms per split (grid z)
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> cv: Conv;
@group(0) @binding(1) var<storage, read> in0: array<f32>;
@group(0) @binding(2) var<storage, read> in1: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

override WG_X: u32 = 8u;
override WG_Y: u32 = 8u;

// in0[base + y * width + x], or 0 outside [0, height) x [0, width).
fn load_2d(base: u32, y: i32, x: i32, height: u32, width: u32) -> f32 {
    let inside = y >= 0 && y < i32(height) && x >= 0 && x < i32(width);
    let index = select(0u, base + u32(y) * width + u32(x), inside);
    return select(0.0, in0[index], inside);
}

fn store_out(index: u32, bias_index: u32, value: f32) {
    var v = value;
    if (cv.flags & 1u) != 0u { v += bias[cv.bias_off + bias_index]; }
    let o = cv.out_off + index;
    if (cv.flags & 2u) != 0u { v += out[o]; }
    out[o] = v;
}
