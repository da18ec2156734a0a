// BatchNorm2d over x [n, c, hw] (PyTorch semantics). Parameters (gamma, beta, running mean and
// variance, num_batches_tracked) live in the flat parameter buffer at the offsets given; batch
// statistics and the backward pass's two sums per channel live in `stats`:
// [mean c][invstd c][sum dy c][sum dy * xhat c]. With flag bit 0 (evaluation) the running
// statistics stand in for the batch's.
struct Params {
    n: u32,
    c: u32,
    hw: u32,
    flags: u32,     // bit 0: running statistics; bit 1: dx adds; bit 2: dgamma/dbeta add;
                    // bit 3: write dgamma/dbeta
    eps: f32,
    momentum: f32,
    x_off: u32,
    dy_off: u32,
    out_off: u32,
    gamma_off: u32,
    beta_off: u32,
    mean_off: u32,  // running mean
    var_off: u32,   // running variance
    count_off: u32, // num_batches_tracked
    dgamma_off: u32,
    dbeta_off: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> dy: array<f32>;
@group(0) @binding(3) var<storage, read_write> params: array<f32>;
@group(0) @binding(4) var<storage, read_write> stats: array<f32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;
@group(0) @binding(6) var<storage, read_write> grads: array<f32>;

fn element(ch: u32, k: u32) -> u32 { return channel_element(ch, k, p.c, p.hw); }

// The mean and inverse standard deviation channel ch normalises with.
fn moments(ch: u32) -> vec2<f32> {
    if (p.flags & 1u) != 0u {
        return vec2<f32>(params[p.mean_off + ch], inverseSqrt(params[p.var_off + ch] + p.eps));
    }
    return vec2<f32>(stats[ch], stats[p.c + ch]);
}


// One workgroup per channel: the batch mean and biased variance (two passes), then the running
// statistics: (1 - momentum) old + momentum new, the variance unbiased; the count goes up by one.
@compute @workgroup_size(CHANNEL_WG)
fn bn_stats(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let ch = wid.x;
    let count = p.n * p.hw;
    var s = 0.0;
    for (var k = lid.x; k < count; k += CHANNEL_WG) { s += x[p.x_off + element(ch, k)]; }
    let mean = channel_sum(lid.x, vec2<f32>(s, 0.0)).x / f32(count);
    var q = 0.0;
    for (var k = lid.x; k < count; k += CHANNEL_WG) {
        let d = x[p.x_off + element(ch, k)] - mean;
        q += d * d;
    }
    let variance = channel_sum(lid.x, vec2<f32>(q, 0.0)).x / f32(count);
    if lid.x == 0u {
        stats[ch] = mean;
        stats[p.c + ch] = inverseSqrt(variance + p.eps);
        let unbiased = variance * f32(count) / f32(max(count, 2u) - 1u);
        params[p.mean_off + ch] = (1.0 - p.momentum) * params[p.mean_off + ch] + p.momentum * mean;
        params[p.var_off + ch] = (1.0 - p.momentum) * params[p.var_off + ch] + p.momentum * unbiased;
        if ch == 0u { params[p.count_off] += 1.0; }
    }
}

// y = (x - mean) invstd gamma + beta.
@compute @workgroup_size(CHANNEL_WG)
fn bn_apply(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = linear_workgroup(wid, nwg) * CHANNEL_WG + lid.x;
    if i >= p.n * p.c * p.hw { return; }
    let ch = (i / p.hw) % p.c;
    let m = moments(ch);
    out[p.out_off + i] = (x[p.x_off + i] - m.x) * m.y * params[p.gamma_off + ch] + params[p.beta_off + ch];
}

// One workgroup per channel: sum dy and sum dy * xhat (kept for the input gradient), which are
// dbeta and dgamma.
@compute @workgroup_size(CHANNEL_WG)
fn bn_backward_reduce(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let ch = wid.x;
    let m = moments(ch);
    var s = 0.0;
    var sx = 0.0;
    for (var k = lid.x; k < p.n * p.hw; k += CHANNEL_WG) {
        let e = element(ch, k);
        let g = dy[p.dy_off + e];
        s += g;
        sx += g * (x[p.x_off + e] - m.x) * m.y;
    }
    let r = channel_sum(lid.x, vec2<f32>(s, sx));
    if lid.x == 0u {
        stats[2u * p.c + ch] = r.x;
        stats[3u * p.c + ch] = r.y;
        if (p.flags & 8u) != 0u {
            var dgamma = r.y;
            var dbeta = r.x;
            if (p.flags & 4u) != 0u {
                dgamma += grads[p.dgamma_off + ch];
                dbeta += grads[p.dbeta_off + ch];
            }
            grads[p.dgamma_off + ch] = dgamma;
            grads[p.dbeta_off + ch] = dbeta;
        }
    }
}

// dx = gamma invstd / N (N dy - sum dy - xhat sum(dy xhat)) through the batch statistics, or
// gamma invstd dy with the running ones.
@compute @workgroup_size(CHANNEL_WG)
fn bn_backward_input(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                     @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = linear_workgroup(wid, nwg) * CHANNEL_WG + lid.x;
    if i >= p.n * p.c * p.hw { return; }
    let ch = (i / p.hw) % p.c;
    let m = moments(ch);
    let scale = params[p.gamma_off + ch] * m.y;
    var g = scale * dy[p.dy_off + i];
    if (p.flags & 1u) == 0u {
        let count = f32(p.n * p.hw);
        let xhat = (x[p.x_off + i] - m.x) * m.y;
        g = scale * (dy[p.dy_off + i] - stats[2u * p.c + ch] / count - xhat * stats[3u * p.c + ch] / count);
    }
    if (p.flags & 2u) != 0u { g += out[p.out_off + i]; }
    out[p.out_off + i] = g;
}
