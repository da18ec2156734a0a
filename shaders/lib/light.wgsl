// Lighting changes (perturb::light, which documents each constant): cast shadows, sun glare,
// night and over-exposure, each a function of the pixel's position and values at intensity t,
// from draws keyed by the image. The CPU reference draws once per image; here every invocation
// draws what it needs (a few hashes). Needs lib/rng.wgsl.
const LIGHT_SHADOW: u32 = 1u;
const LIGHT_GLARE: u32 = 2u;
const LIGHT_NIGHT: u32 = 3u;
const STREAM_LIGHT: u32 = 0x6c696768u;

const SHADOW_LOG2: f32 = -1.7369656;   // log2(0.3): darkness 1 - 0.3^t
const SHADOW_BLUE: f32 = 0.85;
const GLARE_PEAK: f32 = 400.0;
const GLARE_VEIL: f32 = 0.2;
const GLARE_COLOUR: vec3<f32> = vec3<f32>(1.0, 0.95, 0.8);
const GHOST_AT: array<f32, 3> = array<f32, 3>(0.4, 0.9, 1.5);
const GHOST_SIZE: array<f32, 3> = array<f32, 3>(0.035, 0.06, 0.025);
const GHOST_COLOUR: array<vec3<f32>, 3> =
    array<vec3<f32>, 3>(vec3<f32>(0.7, 1.0, 0.8), vec3<f32>(0.8, 0.7, 1.0), vec3<f32>(1.0, 0.8, 0.6));
const GHOST_PEAK: f32 = 90.0;
const NIGHT_SIGMA: f32 = 12.0;
const NIGHT_CAST_LOG2: vec3<f32> = vec3<f32>(-0.3219281, -0.1520031, 0.0);
const HEADLIGHT_PEAK: f32 = 0.85;
const EXPOSURE_GAMMA: f32 = 2.2;
const EXPOSURE_KEEP_LOG2: f32 = -0.7369656; // log2(0.6)

// Hermite step written out (the builtin smoothstep may round differently from the reference).
fn light_step(lo: f32, hi: f32, x: f32) -> f32 {
    let s = clamp((x - lo) / (hi - lo), 0.0, 1.0);
    return s * s * (3.0 - 2.0 * s);
}

fn light_uniform(key: u32, i: u32) -> f32 {
    return rng_uniform(rng_key(key, STREAM_LIGHT, i));
}

// How much of pixel centre p the image's shadows cover: the most of one to three soft-edged
// rotated rectangles.
fn shadow_cover(key: u32, p: vec2<f32>, w: f32, h: f32) -> f32 {
    let count = 1u + pcg_hash(rng_key(key, STREAM_LIGHT, 0u)) % 3u;
    var cover = 0.0;
    for (var s = 0u; s < count; s++) {
        let b = 1u + 6u * s;
        let angle = 3.14159265358979 * light_uniform(key, b + 2u);
        let centre = vec2<f32>(w * light_uniform(key, b), h * (0.35 + 0.65 * light_uniform(key, b + 1u)));
        let dir = vec2<f32>(cos(angle), sin(angle));
        let half_width = w * (0.04 + 0.12 * light_uniform(key, b + 3u));
        let half_length = w * (0.15 + 0.85 * light_uniform(key, b + 4u));
        let soft = 1.0 + 4.0 * light_uniform(key, b + 5u);
        let d = p - centre;
        let along = d.x * dir.x + d.y * dir.y;
        let across = -d.x * dir.y + d.y * dir.x;
        let outside = max(abs(across) - half_width, abs(along) - half_length);
        cover = max(cover, 1.0 - light_step(-soft, soft, outside));
    }
    return cover;
}

fn glare(rgb: vec3<f32>, key: u32, p: vec2<f32>, w: f32, h: f32, t: f32) -> vec3<f32> {
    let sun = vec2<f32>(w * (0.1 + 0.8 * light_uniform(key, 1u)), h * (0.05 + 0.3 * light_uniform(key, 2u)));
    let radius = w * (0.04 + 0.12 * t);
    let r = length(p - sun) / radius;
    let bloom = GLARE_PEAK * t * (exp(-r * r) + GLARE_VEIL * exp(-r / 4.0));
    var out = rgb + bloom * GLARE_COLOUR;
    let centre = vec2<f32>(0.5 * w, 0.5 * h);
    for (var k = 0u; k < 3u; k++) {
        let ghost = centre + (centre - sun) * GHOST_AT[k];
        let size = w * GHOST_SIZE[k];
        let disc = GHOST_PEAK * t * (1.0 - light_step(0.7 * size, size, length(p - ghost)));
        out += disc * GHOST_COLOUR[k];
    }
    return out;
}

fn night(rgb: vec3<f32>, key: u32, p: vec2<f32>, pixel: u32, w: f32, h: f32, t: f32) -> vec3<f32> {
    let dim = exp2(-t);
    var beam = 0.0;
    if (pcg_hash(rng_key(key, STREAM_LIGHT, 20u)) & 1u) == 1u {
        let dx = (p.x - 0.5 * w) / (w * (0.15 + 0.35 * p.y / h));
        beam = HEADLIGHT_PEAK * light_step(0.35, 1.0, p.y / h) * exp(-dx * dx);
    }
    var out: vec3<f32>;
    for (var c = 0u; c < 3u; c++) {
        let noise = rng_gaussian(rng_key(key, 3u * pixel + c, STREAM_LIGHT));
        let ambient = 255.0 * pow(rgb[c] / 255.0, 1.0 + t) * dim;
        out[c] = max(ambient, rgb[c] * beam) * exp2(t * NIGHT_CAST_LOG2[c]) + NIGHT_SIGMA * t * noise;
    }
    return out;
}

fn overexpose(rgb: vec3<f32>, t: f32) -> vec3<f32> {
    let keep = exp2(t * EXPOSURE_KEEP_LOG2);
    let linear = pow(rgb / 255.0, vec3<f32>(EXPOSURE_GAMMA)) * (1.0 + 2.0 * t);
    let clipped = 255.0 * pow(min(linear, vec3<f32>(1.0)), vec3<f32>(1.0 / EXPOSURE_GAMMA));
    return 255.0 - (255.0 - clipped) * keep;
}

// Pixel (x, y) of an image of w x h with values rgb (0..255) under lighting `kind` at t,
// unrounded and unclamped.
fn light_pixel(rgb: vec3<f32>, kind: u32, t: f32, key: u32, x: u32, y: u32, width: u32, height: u32) -> vec3<f32> {
    let w = f32(width);
    let h = f32(height);
    let p = vec2<f32>(f32(x) + 0.5, f32(y) + 0.5);
    if kind == LIGHT_SHADOW {
        let dark = (1.0 - exp2(t * SHADOW_LOG2)) * shadow_cover(key, p, w, h);
        return rgb * vec3<f32>(1.0 - dark, 1.0 - dark, 1.0 - SHADOW_BLUE * dark);
    }
    if kind == LIGHT_GLARE { return glare(rgb, key, p, w, h, t); }
    if kind == LIGHT_NIGHT { return night(rgb, key, p, y * width + x, w, h, t); }
    return overexpose(rgb, t);
}
