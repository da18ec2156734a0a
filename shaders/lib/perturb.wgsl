// What the perturbation passes share: the per-image parameter set and image addressing.
//
// A Spec is fully resolved: every op of the catalogue (and every Combined case) is some Spec,
// so one dispatch serves a batch whose images each have their own op and intensity.
// Channel c (R, G, B, H, S, V) becomes round((1 - amount_c) * v + amount_c * target_c); blur_k = 1
// means no blur, noise_sigma = 0 no noise, distort = 0 no distortion, light = 0 no lighting. Images are HWC RGB u8,
// packed four bytes to a u32, each image starting on a word.
struct Spec {
    amount_r: f32, amount_g: f32, amount_b: f32,
    amount_h: f32, amount_s: f32, amount_v: f32,
    target_r: f32, target_g: f32, target_b: f32,
    target_h: f32, target_s: f32, target_v: f32,
    blur_k: u32,
    noise_sigma: f32,
    distort: f32,
    noise_key: u32,     // this image's noise stream, and its lighting's draws
    light: u32,         // a lighting change applied last (LIGHT_* in lib/light.wgsl; 0: none)
    light_level: f32,   // its intensity
}

struct Shape {
    batch: u32,
    height: u32,
    width: u32,
    image_words: u32, // u32 words per packed u8 image
    flags: u32,       // bit 0: finish writes the f32 CHW network input; bit 1: finish writes
                      // the 8-bit HWC result; bit 2: colour writes the clean f32 CHW target;
                      // bit 3: the source is an 8-bit HWC result, not packed bytes;
                      // bit 4: only the images listed in `images` (workgroup z indexes the list)
    network_off: u32, // where the network input starts (a view of several blocks of the batch)
    _pad1: u32,
    _pad2: u32,
}

fn pixel_count(s: Shape) -> u32 { return s.height * s.width; }
