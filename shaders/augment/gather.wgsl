// Gather a batch of packed u8 images from one chunk of the GPU-resident data set by index,
// mirrored left-right where the batch position's flag says so (the input stage's flip).
// A data set larger than one storage binding lives in several chunks; the launcher issues one
// dispatch per chunk, and each fills the batch positions whose index falls in its chunk.
struct Params {
    count: u32,       // batch size
    image_words: u32,
    first: u32,       // index of the chunk's first image
    images: u32,      // images in the chunk
    width: u32,       // pixels in a row (HWC RGB images)
    image_bytes: u32, // bytes of an image before the padding of its last word
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> indices: array<u32>;
@group(0) @binding(2) var<storage, read> mirrored: array<u32>;
@group(0) @binding(3) var<storage, read> chunk: array<u32>;
@group(0) @binding(4) var<storage, read_write> out: array<u32>;

override WG: u32 = 256u;

// Byte `t` of image `base` (its first word) read from the column mirrored about the centre:
// pixel (y, x) takes pixel (y, width - 1 - x), each channel its own.
fn mirrored_byte(base: u32, t: u32) -> u32 {
    if t >= p.image_bytes { return 0u; }
    let pixel = t / 3u;
    let y = pixel / p.width;
    let x = pixel - y * p.width;
    let s = (y * p.width + (p.width - 1u - x)) * 3u + (t - pixel * 3u);
    return (chunk[base + s / 4u] >> ((s % 4u) * 8u)) & 0xffu;
}

@compute @workgroup_size(WG)
fn gather(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = linear_workgroup(wid, nwg) * WG + lid.x;
    if i >= p.count * p.image_words { return; }
    let b = i / p.image_words;
    let w = i - b * p.image_words;
    let index = indices[b];
    if index < p.first || index >= p.first + p.images { return; }
    let base = (index - p.first) * p.image_words;
    if mirrored[b] == 0u {
        out[i] = chunk[base + w];
        return;
    }
    var word = 0u;
    for (var k = 0u; k < 4u; k++) {
        word |= mirrored_byte(base, w * 4u + k) << (k * 8u);
    }
    out[i] = word;
}
