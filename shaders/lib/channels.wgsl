// Per-channel reductions over [n, c, hw] tensors (BatchNorm, AdvBN), one workgroup per channel.

const CHANNEL_WG: u32 = 256u;
var<workgroup> channel_partial: array<vec2<f32>, CHANNEL_WG>;

// Element k (0 .. n hw) of channel ch: its index in [n, c, hw].
fn channel_element(ch: u32, k: u32, c: u32, hw: u32) -> u32 { return (k / hw) * c * hw + ch * hw + k % hw; }

// The workgroup's sum of two values per invocation; every invocation gets it, and the scratch
// is free again for the next reduction when it returns.
fn channel_sum(lid: u32, v: vec2<f32>) -> vec2<f32> {
    channel_partial[lid] = v;
    workgroupBarrier();
    for (var half = CHANNEL_WG / 2u; half > 0u; half /= 2u) {
        if lid < half { channel_partial[lid] += channel_partial[lid + half]; }
        workgroupBarrier();
    }
    let total = channel_partial[0];
    workgroupBarrier();
    return total;
}
