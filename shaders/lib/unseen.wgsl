// What the Unseen kernels share: the per-image spec, the image shape, one binding list, and the
// pixel addressing. Every kernel runs over the whole batch and leaves alone the images whose
// spec names another corruption, so a batch can mix corruptions and severities.
//
// Per-severity parameters live in `tables` (words laid out by `Params::words` in
// `src/perturb/unseen/mod.rs`); a spec's `table` is where its corruption's start.
struct Unseen {
    kind: u32,          // KIND_*, or 0: another pass (or none) handles the image
    severity: u32,
    key: u32,           // the image's random key
    table: u32,
    sin_a: f32,         // motion angle (of the image, or of snow's layer)
    cos_a: f32,
    frost_offset: u32,  // frost: the crop's first texel and the texture's row stride
    frost_stride: u32,
}

struct Shape {
    batch: u32,
    height: u32,
    width: u32,
    image_words: u32,   // u32 words per packed u8 source image
    flags: u32,         // bit 0: write the f32 CHW network input; bit 1: the 8-bit HWC result
    scratch_words: u32, // f32 scratch per image (JPEG planes, snow's layer)
    _pad0: u32,
    _pad1: u32,
}

const KIND_JPEG: u32 = 1u;
const KIND_PIXELATE: u32 = 2u;
const KIND_FOG: u32 = 3u;
const KIND_FROST: u32 = 4u;
const KIND_SNOW: u32 = 5u;
const KIND_MOTION: u32 = 6u;
const KIND_ZOOM: u32 = 7u;
const KIND_RAIN: u32 = 8u;

const TILE: u32 = 8u;

@group(0) @binding(0) var<uniform> shape: Shape;
@group(0) @binding(1) var<storage, read> specs: array<Unseen>;
@group(0) @binding(2) var<storage, read> source: array<u32>;
@group(0) @binding(3) var<storage, read> tables: array<u32>;
@group(0) @binding(4) var<storage, read> fog_maps: array<f32>;
@group(0) @binding(5) var<storage, read> frost_texels: array<u32>;
@group(0) @binding(6) var<storage, read_write> scratch: array<f32>;
@group(0) @binding(7) var<storage, read_write> network: array<f32>;
// The 8-bit result, one u32 per channel value, HWC.
@group(0) @binding(8) var<storage, read_write> bytes: array<u32>;

fn table_f32(i: u32) -> f32 { return bitcast<f32>(tables[i]); }

// Channel c of source pixel (y, x), 0..255, both clamped to the image.
fn value_at(image: u32, y: i32, x: i32, c: u32) -> u32 {
    let yy = u32(clamp(y, 0, i32(shape.height) - 1));
    let xx = u32(clamp(x, 0, i32(shape.width) - 1));
    let byte = (yy * shape.width + xx) * 3u + c;
    let word = source[image * shape.image_words + byte / 4u];
    return (word >> (8u * (byte % 4u))) & 255u;
}

fn pixel_at(image: u32, y: i32, x: i32) -> vec3<f32> {
    return vec3<f32>(f32(value_at(image, y, x, 0u)), f32(value_at(image, y, x, 1u)), f32(value_at(image, y, x, 2u)));
}

// The package's cast to u8 of a value already clipped to [0, 255].
fn floor_u8(v: vec3<f32>) -> vec3<f32> { return floor(clamp(v, vec3<f32>(0.0), vec3<f32>(255.0))); }

// Write 8-bit values to the outputs the flags name.
fn store(image: u32, y: u32, x: u32, rgb: vec3<f32>) {
    let pixels = shape.height * shape.width;
    let p = y * shape.width + x;
    if (shape.flags & 1u) != 0u {
        let base = image * 3u * pixels + p;
        network[base] = rgb.x / 255.0;
        network[base + pixels] = rgb.y / 255.0;
        network[base + 2u * pixels] = rgb.z / 255.0;
    }
    if (shape.flags & 2u) != 0u {
        let i = 3u * (image * pixels + p);
        bytes[i] = u32(rgb.x);
        bytes[i + 1u] = u32(rgb.y);
        bytes[i + 2u] = u32(rgb.z);
    }
}

// The image pixel of a TILE x TILE invocation (workgroup x over columns, y over rows, z the
// image), and whether it is inside an image of `kind`.
struct At { image: u32, y: u32, x: u32, ok: bool }

fn tile_at(wid: vec3<u32>, lid: vec3<u32>, kind: u32) -> At {
    let x = wid.x * TILE + lid.x;
    let y = wid.y * TILE + lid.y;
    let ok = x < shape.width && y < shape.height && specs[wid.z].kind == kind;
    return At(wid.z, y, x, ok);
}

// Motion tap i: offset (rows, cols) = (ceil(i sin a - 0.5), ceil(i cos a - 0.5)).
fn motion_offset(i: u32, sp: Unseen) -> vec2<i32> {
    let t = f32(i);
    return vec2<i32>(i32(ceil(t * sp.sin_a - 0.5)), i32(ceil(t * sp.cos_a - 0.5)));
}

// scipy's order-1 zoom on one axis: the window's two samples (absolute) and the weight of the
// second, for output o. Axis words at `at`: start, length, zoomed length, step.
struct Tap { lo: u32, hi: u32, frac: f32 }

fn zoom_tap(at: u32, o: u32) -> Tap {
    let start = tables[at];
    let len = tables[at + 1u];
    let p = f32(o) * table_f32(at + 3u);
    let i0 = min(u32(floor(p)), len - 1u);
    let i1 = min(i0 + 1u, len - 1u);
    return Tap(start + i0, start + i1, p - f32(i0));
}
