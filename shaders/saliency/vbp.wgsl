// VisualBackProp (Bojarski et al. 2016): where a convolutional network looks.
//   channel_mean: each image's feature maps [channels, h, w] averaged over channels, of their
//                 positive part (a ReLU network's maps as they are; an ELU one's below 0 count
//                 as silent, not as negative evidence)
//   spread:       a deeper averaged map scaled up to the shallower one's size by a transposed
//                 convolution whose weights are all 1 (the kernel, stride and padding of the
//                 layers between), times the shallower map: out[y, x] = shallow[y, x] * sum of
//                 deep[i, j] over the (i, j) whose window i*stride - pad .. + kernel covers (y, x)
//   normalize:    each image's map scaled to [0, 1] (all 0 where it is flat), one workgroup
//                 an image
struct Params {
    batch: u32,
    channels: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    kernel_h: u32,
    kernel_w: u32,
    stride_h: u32,
    stride_w: u32,
    pad_h: u32,
    pad_w: u32,
    in_off: u32,
    out_off: u32,
    shallow_off: u32,
    has_shallow: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
// Feature maps (channel_mean, may hold halves) or the deeper averaged map (spread).
@group(0) @binding(1) var<storage, read> a: array<elem1>;
@group(0) @binding(2) var<storage, read> shallow: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

override WG: u32 = 256u;

@compute @workgroup_size(WG)
fn channel_mean(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let i = linear_workgroup(wid, nwg) * WG + lid;
    let plane = p.in_h * p.in_w;
    if i >= p.batch * plane { return; }
    let n = i / plane;
    let at = i - n * plane;
    var sum = 0.0;
    for (var c = 0u; c < p.channels; c++) {
        sum += max(f32(a[p.in_off + (n * p.channels + c) * plane + at]), 0.0);
    }
    out[p.out_off + i] = sum / f32(p.channels);
}

// The deeper positions i whose window [i*stride - pad, i*stride - pad + kernel) holds y.
fn window(y: u32, stride: u32, pad: u32, kernel: u32, size: u32) -> vec2<u32> {
    let shifted = i32(y + pad);
    let first = max(shifted - i32(kernel) + i32(stride), 0) / i32(stride);
    let last = min(shifted / i32(stride), i32(size) - 1);
    return vec2<u32>(u32(first), u32(max(last + 1, first)));
}

@compute @workgroup_size(WG)
fn spread(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let i = linear_workgroup(wid, nwg) * WG + lid;
    let plane = p.out_h * p.out_w;
    if i >= p.batch * plane { return; }
    let n = i / plane;
    let y = (i - n * plane) / p.out_w;
    let x = i - n * plane - y * p.out_w;
    let rows = window(y, p.stride_h, p.pad_h, p.kernel_h, p.in_h);
    let cols = window(x, p.stride_w, p.pad_w, p.kernel_w, p.in_w);
    var sum = 0.0;
    for (var r = rows.x; r < rows.y; r++) {
        for (var c = cols.x; c < cols.y; c++) {
            sum += f32(a[p.in_off + (n * p.in_h + r) * p.in_w + c]);
        }
    }
    if p.has_shallow != 0u { sum *= shallow[p.shallow_off + i]; }
    out[p.out_off + i] = sum;
}

var<workgroup> lows: array<f32, 256>;
var<workgroup> highs: array<f32, 256>;

// One workgroup of 256 per image (WG is not used: the tree needs its size fixed).
@compute @workgroup_size(256)
fn normalize(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let n = linear_workgroup(wid, nwg);
    let plane = p.out_h * p.out_w;
    let base = p.out_off + n * plane;
    var low = 3.4e38;
    var high = -3.4e38;
    if n < p.batch {
        for (var k = lid; k < plane; k += 256u) {
            low = min(low, out[base + k]);
            high = max(high, out[base + k]);
        }
    }
    lows[lid] = low;
    highs[lid] = high;
    workgroupBarrier();
    for (var span = 128u; span > 0u; span /= 2u) {
        if lid < span {
            lows[lid] = min(lows[lid], lows[lid + span]);
            highs[lid] = max(highs[lid], highs[lid + span]);
        }
        workgroupBarrier();
    }
    if n >= p.batch { return; }
    let range = highs[0] - lows[0];
    for (var k = lid; k < plane; k += 256u) {
        out[base + k] = select(0.0, (out[base + k] - lows[0]) / range, range > 0.0);
    }
}
