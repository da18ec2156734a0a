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
    flags: u32,     // bit 0: add bias; bit 1: accumulate into out; bits 2..3: activation (lib/activate.wgsl)
    k_split: u32,   // weight gradient: reduction terms per split (grid z)
    act_shift: i32, // index in act_y of in0[i] or in1[i] (whichever reads through it) minus i
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> cv: Conv;
// Inputs, output and act_y may hold halves (elemI, see the prelude); the bias is a parameter.
@group(0) @binding(1) var<storage, read> in0: array<elem1>;
@group(0) @binding(2) var<storage, read> in1: array<elem2>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<elem4>;
// The forward output of a fused activation, when in0 or in1 is its output's gradient: that
// input is read times the activation's derivative there (its backward pass, done on the fly).
@group(0) @binding(5) var<storage, read> act_y: array<elem5>;

override WG_X: u32 = 8u;
override WG_Y: u32 = 8u;
// False when no tap can fall outside the input (no padding): the launcher then lets loads skip
// the bounds test, which costs as much as the multiply-add it guards.
override PADDED: bool = true;
// Activation codes (lib/activate.wgsl) whose derivative in0 / in1 is read through; 0: none.
override IN0_DERIVATIVE: u32 = 0u;
override IN1_DERIVATIVE: u32 = 0u;

fn through_derivative(code: u32, value: f32, i: u32) -> f32 {
    return value * derivative(code, f32(act_y[u32(i32(i) + cv.act_shift)]));
}
fn in0_at(i: u32) -> f32 {
    if IN0_DERIVATIVE == 0u { return f32(in0[i]); }
    return through_derivative(IN0_DERIVATIVE, f32(in0[i]), i);
}
fn in1_at(i: u32) -> f32 {
    if IN1_DERIVATIVE == 0u { return f32(in1[i]); }
    return through_derivative(IN1_DERIVATIVE, f32(in1[i]), i);
}

// in0[index] where index = row * width + column plus an image base, all pre-added by the
// caller; 0 when (row, column) is outside [0, height) x [0, width).
fn load_2d(index: i32, row: i32, column: i32, height: u32, width: u32) -> f32 {
    if !PADDED { return in0_at(u32(index)); }
    let inside = row >= 0 && row < i32(height) && column >= 0 && column < i32(width);
    return select(0.0, in0_at(select(0u, u32(index), inside)), inside);
}

// Step a mixed-radix counter (slow, mid, fast) with digits below (-, mid_n, fast_n) by one.
fn count_up(c: vec3<u32>, mid_n: u32, fast_n: u32) -> vec3<u32> {
    var n = c + vec3<u32>(0u, 0u, 1u);
    if n.z == fast_n { n = vec3<u32>(n.x, n.y + 1u, 0u); }
    if n.y == mid_n { n = vec3<u32>(n.x + 1u, 0u, 0u); }
    return n;
}

// The digits of k in that counter (used once per block; the k loop steps with count_up).
fn count_from(k: u32, mid_n: u32, fast_n: u32) -> vec3<u32> {
    let slow = k / (mid_n * fast_n);
    let rest = k - slow * mid_n * fast_n;
    let mid = rest / fast_n;
    return vec3<u32>(slow, mid, rest - mid * fast_n);
}

fn store_out(index: u32, bias_index: u32, value: f32) {
    var v = value;
    if (cv.flags & 1u) != 0u { v += bias[cv.bias_off + bias_index]; }
    let o = cv.out_off + index;
    if (cv.flags & 2u) != 0u { v += f32(out[o]); }
    out[o] = elem4(activate(epilogue_activation(cv.flags), v));
}
