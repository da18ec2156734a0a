// Activations (lib/activate.wgsl; Tanh and LeakyReLU here, no epilogue applies them) and their backward passes.
// Backward uses the forward *output* y, which determines the derivative of each (ELU with alpha = 1: y > 0 ? 1 : y + 1;
// tanh: 1 - y^2; LeakyReLU with a positive slope: y > 0 ? 1 : slope).
struct Params {
    n: u32,
    out_off: u32,
    x_off: u32,     // forward: input x; backward: forward output y
    dy_off: u32,
    accumulate: u32, // backward: add into out instead of overwriting
    slope: f32,      // LeakyReLU's slope below zero
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
// Any of them may hold halves (elemI, see the prelude).
@group(0) @binding(1) var<storage, read> x: array<elem1>;
@group(0) @binding(2) var<storage, read> dy: array<elem2>;
@group(0) @binding(3) var<storage, read_write> out: array<elem3>;

override WG: u32 = 256u;
// The activation code (lib/activate.wgsl) scale_by_derivative differentiates.
override KIND: u32 = 0u;


fn index(wid: vec3<u32>, nwg: vec3<u32>, lid: vec3<u32>) -> u32 {
    return linear_workgroup(wid, nwg) * WG + lid.x;
}

fn store_grad(i: u32, g: f32) {
    let o = p.out_off + i;
    out[o] = elem3(select(g, f32(out[o]) + g, p.accumulate != 0u));
}

fn x_at(i: u32) -> f32 { return f32(x[p.x_off + i]); }
fn dy_at(i: u32) -> f32 { return f32(dy[p.dy_off + i]); }
fn store_out(i: u32, v: f32) { out[p.out_off + i] = elem3(v); }

@compute @workgroup_size(WG)
fn elu_forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = index(wid, nwg, lid);
    if i < p.n { store_out(i, elu(x_at(i))); }
}

@compute @workgroup_size(WG)
fn relu_forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = index(wid, nwg, lid);
    if i < p.n { store_out(i, relu(x_at(i))); }
}

@compute @workgroup_size(WG)
fn sigmoid_forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                   @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = index(wid, nwg, lid);
    if i < p.n { store_out(i, sigmoid(x_at(i))); }
}

@compute @workgroup_size(WG)
fn elu_backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = index(wid, nwg, lid);
    if i < p.n { store_grad(i, dy_at(i) * elu_grad(x_at(i))); }
}

@compute @workgroup_size(WG)
fn relu_backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                 @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = index(wid, nwg, lid);
    if i < p.n { store_grad(i, dy_at(i) * relu_grad(x_at(i))); }
}

@compute @workgroup_size(WG)
fn sigmoid_backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                    @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = index(wid, nwg, lid);
    if i < p.n { store_grad(i, dy_at(i) * sigmoid_grad(x_at(i))); }
}

// out *= f'(y) in place (x holds y): a fused activation's backward pass on its own.
@compute @workgroup_size(WG)
fn scale_by_derivative(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                       @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = index(wid, nwg, lid);
    if i < p.n { store_out(i, f32(out[p.out_off + i]) * derivative(KIND, x_at(i))); }
}

// tanh saturates to +-1 in f32 beyond |v| = 9; the clamp keeps exp-based implementations finite.
fn tanh_of(v: f32) -> f32 { return tanh(clamp(v, -9.0, 9.0)); }
fn leaky_relu(v: f32) -> f32 { return select(p.slope * v, v, v > 0.0); }

@compute @workgroup_size(WG)
fn tanh_forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = index(wid, nwg, lid);
    if i < p.n { store_out(i, tanh_of(x_at(i))); }
}

@compute @workgroup_size(WG)
fn tanh_backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                 @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = index(wid, nwg, lid);
    if i < p.n { let y = x_at(i); store_grad(i, dy_at(i) * (1.0 - y * y)); }
}

@compute @workgroup_size(WG)
fn leaky_relu_forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                      @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = index(wid, nwg, lid);
    if i < p.n { store_out(i, leaky_relu(x_at(i))); }
}

@compute @workgroup_size(WG)
fn leaky_relu_backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                       @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = index(wid, nwg, lid);
    if i < p.n { store_grad(i, dy_at(i) * select(p.slope, 1.0, x_at(i) > 0.0)); }
}
