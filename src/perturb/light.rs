//! Light the paper never tried (docs/perturbations.md, Lighting): cast shadows, sun glare, night
//! and over-exposure. Each is a function of a pixel's position and value at an intensity t (t = 0
//! changes nothing; severity s of the `lighting` suite is t = s / 5), from draws keyed by the
//! image, so it runs as the last step of the perturbation passes (`shaders/lib/light.wgsl`, the
//! GPU twin, recomputes the draws per pixel; this reference draws them once per image) and can be
//! a training op like the paper's 15.

use super::rng::{self, rng_key};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Lighting {
    /// One to three soft-edged dark rectangles (long ones are bands across the road).
    Shadow,
    /// A sun near the horizon: a saturating bloom, a veil over the frame and three ghost discs.
    Glare,
    /// A gamma-darkened, dimmed frame with a blue cast and sensor noise; in half of them
    /// headlights light the road ahead.
    Night,
    /// Strong sun: exposure raised in linear light, highlights clipped, the shadows veiled.
    Overexposure,
}

/// The `lighting` suite's five severities as intensities.
pub const LEVELS: [f32; 5] = [0.2, 0.4, 0.6, 0.8, 1.0];

/// Stream of the per-image draws and of night's noise (`STREAM_LIGHT` in `shaders/lib/light.wgsl`).
pub const STREAM_LIGHT: u32 = 0x6c69_6768;

impl Lighting {
    pub const ALL: [Lighting; 4] = [Lighting::Shadow, Lighting::Glare, Lighting::Night, Lighting::Overexposure];

    pub fn name(self) -> &'static str {
        match self {
            Lighting::Shadow => "shadow",
            Lighting::Glare => "glare",
            Lighting::Night => "night",
            Lighting::Overexposure => "overexposure",
        }
    }

    /// Its number in a spec's `light` word (`LIGHT_*` in `shaders/lib/light.wgsl`; 0 is none).
    pub fn kind(self) -> u32 {
        Lighting::ALL.iter().position(|&l| l == self).expect("every lighting is in ALL") as u32 + 1
    }

    pub fn of_kind(kind: u32) -> Option<Lighting> {
        Lighting::ALL.get((kind as usize).checked_sub(1)?).copied()
    }
}

/// Shadow darkness at t: 1 - 0.3^t (0.21, 0.38, 0.51, 0.62, 0.70 at the five severities;
/// Albumentations' RandomShadow darkens by 0.5).
pub fn shadow_darkness(t: f32) -> f32 {
    1.0 - (t * SHADOW_LOG2).exp2()
}
const SHADOW_LOG2: f32 = -1.736_965_6; // log2(0.3)
/// The blue channel is darkened less in a shadow: it is still lit by the sky.
const SHADOW_BLUE: f32 = 0.85;

/// Glare: peak bloom per unit t (grey levels; the radius is w (0.04 + 0.12 t)), the share of a
/// wide veil (falling off over four radii) beside it, and the sun's colour.
const GLARE_PEAK: f32 = 400.0;
const GLARE_VEIL: f32 = 0.2;
const GLARE_COLOUR: [f32; 3] = [1.0, 0.95, 0.8];
/// Ghosts: where each sits on the line from the sun through the centre (the centre plus this
/// many times the sun's offset from it, mirrored), its radius as a share of the width, and colour.
const GHOST_AT: [f32; 3] = [0.4, 0.9, 1.5];
const GHOST_SIZE: [f32; 3] = [0.035, 0.06, 0.025];
const GHOST_COLOUR: [[f32; 3]; 3] = [[0.7, 1.0, 0.8], [0.8, 0.7, 1.0], [1.0, 0.8, 0.6]];
const GHOST_PEAK: f32 = 90.0;

/// Night: noise sigma per unit t (grey levels) and the blue cast's log2 gains per unit t
/// (red 0.8^t, green 0.9^t).
const NIGHT_SIGMA: f32 = 12.0;
const NIGHT_CAST_LOG2: [f32; 3] = [-0.321_928_1, -0.152_003_1, 0.0];
/// The headlights' share of the day's light at the centre of their beam (which lights the
/// lower frame, widening towards the car); the frame elsewhere gets the dimmed ambient light.
const HEADLIGHT_PEAK: f32 = 0.85;

/// Over-exposure: the sRGB-like gamma it works in, and the contrast kept, 0.6^t.
const EXPOSURE_GAMMA: f32 = 2.2;
const EXPOSURE_KEEP_LOG2: f32 = -0.736_965_6; // log2(0.6)

/// Exposure gain at t: 1 + 2t (3x at t = 1, DonkeyCar's brightness ceiling).
pub fn exposure_gain(t: f32) -> f32 {
    1.0 + 2.0 * t
}

/// Hermite step, as WGSL's `smoothstep` defines it (written out on both sides, so that the GPU's
/// builtin cannot differ).
fn step(lo: f32, hi: f32, x: f32) -> f32 {
    let s = ((x - lo) / (hi - lo)).clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

/// As WGSL's `length(a - b)` (not `hypot`, which rounds differently).
fn distance(a: [f32; 2], b: [f32; 2]) -> f32 {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    (dx * dx + dy * dy).sqrt()
}

fn uniform(key: u32, i: u32) -> f32 {
    rng::uniform(rng_key(key, STREAM_LIGHT, i))
}

/// One shadow: a rotated rectangle (centre, unit direction, half sizes) with a soft edge.
#[derive(Clone, Copy, Debug)]
struct Rectangle {
    centre: [f32; 2],
    along: [f32; 2],
    half_width: f32,
    half_length: f32,
    soft: f32,
}

impl Rectangle {
    /// How much of pixel centre p it covers: 1 inside, 0 beyond its soft edge.
    fn cover(&self, p: [f32; 2]) -> f32 {
        let d = [p[0] - self.centre[0], p[1] - self.centre[1]];
        let along = d[0] * self.along[0] + d[1] * self.along[1];
        let across = -d[0] * self.along[1] + d[1] * self.along[0];
        let outside = (across.abs() - self.half_width).max(along.abs() - self.half_length);
        1.0 - step(-self.soft, self.soft, outside)
    }
}

/// What a lighting change draws for one image, and its intensity.
#[derive(Clone, Debug)]
pub struct Light {
    pub lighting: Lighting,
    pub t: f32,
    key: u32,
    width: f32,
    height: f32,
    shadows: Vec<Rectangle>,
    sun: [f32; 2],
    headlights: bool,
}

impl Light {
    /// The draws of image `key` for `lighting` at intensity `t` on a `height` x `width` image.
    pub fn new(lighting: Lighting, t: f32, key: u32, height: usize, width: usize) -> Light {
        let (w, h) = (width as f32, height as f32);
        let count = 1 + rng::pcg_hash(rng_key(key, STREAM_LIGHT, 0)) % 3;
        let shadows = (0..count)
            .map(|s| {
                let b = 1 + 6 * s;
                let angle = std::f32::consts::PI * uniform(key, b + 2);
                Rectangle {
                    centre: [w * uniform(key, b), h * (0.35 + 0.65 * uniform(key, b + 1))],
                    along: [angle.cos(), angle.sin()],
                    half_width: w * (0.04 + 0.12 * uniform(key, b + 3)),
                    half_length: w * (0.15 + 0.85 * uniform(key, b + 4)),
                    soft: 1.0 + 4.0 * uniform(key, b + 5),
                }
            })
            .collect();
        let sun = [w * (0.1 + 0.8 * uniform(key, 1)), h * (0.05 + 0.3 * uniform(key, 2))];
        let headlights = rng::pcg_hash(rng_key(key, STREAM_LIGHT, 20)) & 1 == 1;
        Light { lighting, t, key, width: w, height: h, shadows, sun, headlights }
    }

    /// How much of pixel (x, y) the shadows cover: 0 (untouched) to 1.
    pub fn cover(&self, x: usize, y: usize) -> f32 {
        let p = [x as f32 + 0.5, y as f32 + 0.5];
        self.shadows.iter().fold(0.0f32, |m, r| m.max(r.cover(p)))
    }

    /// Where the glare's sun is (pixel coordinates).
    pub fn sun(&self) -> [f32; 2] {
        self.sun
    }

    /// Whether night's headlights are on.
    pub fn headlights(&self) -> bool {
        self.headlights
    }

    /// Pixel (x, y) of values `rgb` (0..255) relit, unrounded and unclamped.
    pub fn pixel(&self, rgb: [f32; 3], x: usize, y: usize) -> [f32; 3] {
        let (w, h, t) = (self.width, self.height, self.t);
        let p = [x as f32 + 0.5, y as f32 + 0.5];
        match self.lighting {
            Lighting::Shadow => {
                let dark = shadow_darkness(t) * self.cover(x, y);
                [rgb[0] * (1.0 - dark), rgb[1] * (1.0 - dark), rgb[2] * (1.0 - SHADOW_BLUE * dark)]
            }
            Lighting::Glare => {
                let radius = w * (0.04 + 0.12 * t);
                let r = distance(p, self.sun) / radius;
                let bloom = GLARE_PEAK * t * ((-r * r).exp() + GLARE_VEIL * (-r / 4.0).exp());
                let mut out = std::array::from_fn(|c| rgb[c] + bloom * GLARE_COLOUR[c]);
                let centre = [0.5 * w, 0.5 * h];
                for k in 0..3 {
                    let ghost = [
                        centre[0] + (centre[0] - self.sun[0]) * GHOST_AT[k],
                        centre[1] + (centre[1] - self.sun[1]) * GHOST_AT[k],
                    ];
                    let size = w * GHOST_SIZE[k];
                    let q = distance(p, ghost);
                    let disc = GHOST_PEAK * t * (1.0 - step(0.7 * size, size, q));
                    for c in 0..3 {
                        out[c] += disc * GHOST_COLOUR[k][c];
                    }
                }
                out
            }
            Lighting::Night => {
                let dim = (-t).exp2();
                let beam = if self.headlights {
                    let dx = (p[0] - 0.5 * w) / (w * (0.15 + 0.35 * p[1] / h));
                    HEADLIGHT_PEAK * step(0.35, 1.0, p[1] / h) * (-dx * dx).exp()
                } else {
                    0.0
                };
                let pixel = (y * self.width as usize + x) as u32;
                std::array::from_fn(|c| {
                    let noise = rng::gaussian(rng_key(self.key, 3 * pixel + c as u32, STREAM_LIGHT));
                    let ambient = 255.0 * (rgb[c] / 255.0).powf(1.0 + t) * dim;
                    ambient.max(rgb[c] * beam) * (t * NIGHT_CAST_LOG2[c]).exp2() + NIGHT_SIGMA * t * noise
                })
            }
            Lighting::Overexposure => {
                let keep = (t * EXPOSURE_KEEP_LOG2).exp2();
                rgb.map(|v| {
                    let linear = (v / 255.0).powf(EXPOSURE_GAMMA) * exposure_gain(t);
                    let clipped = 255.0 * linear.min(1.0).powf(1.0 / EXPOSURE_GAMMA);
                    255.0 - (255.0 - clipped) * keep
                })
            }
        }
    }

    /// Relight an 8-bit HWC image in place, rounded and clamped as the GPU does.
    pub fn apply(&self, image: &mut [u8]) {
        let width = self.width as usize;
        for (i, px) in image.chunks_exact_mut(3).enumerate() {
            let out = self.pixel([px[0], px[1], px[2]].map(f32::from), i % width, i / width);
            for c in 0..3 {
                px[c] = out[c].round_ties_even().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_lighting_has_a_name_and_a_kind() {
        for l in Lighting::ALL {
            assert_eq!(Lighting::of_kind(l.kind()), Some(l));
        }
        assert_eq!(Lighting::of_kind(0), None);
        assert_eq!(Lighting::of_kind(5), None);
    }

    /// The parameters docs/perturbations.md states, by hand.
    #[test]
    fn severities_give_the_stated_parameters() {
        let darkness = LEVELS.map(|t| (shadow_darkness(t) * 1000.0).round() / 1000.0);
        assert_eq!(darkness, [0.214, 0.382, 0.514, 0.618, 0.7]);
        assert_eq!(LEVELS.map(|t| (exposure_gain(t) * 10.0).round() / 10.0), [1.4, 1.8, 2.2, 2.6, 3.0]);
        assert!(((EXPOSURE_KEEP_LOG2).exp2() - 0.6).abs() < 1e-6);
        assert!((NIGHT_CAST_LOG2[0].exp2() - 0.8).abs() < 1e-6 && (NIGHT_CAST_LOG2[1].exp2() - 0.9).abs() < 1e-6);
    }

    /// A hand case: a 1x1 grey image over-exposed at t = 1: 128/255 = 0.502, linear 0.2195,
    /// x3 = 0.6586, back 0.8271 -> 210.9, contrast 0.6 kept: 255 - 44.1 x 0.6 = 228.55 -> 229;
    /// black becomes 255 x 0.4 = 102 (the veil), white stays.
    #[test]
    fn overexposure_by_hand() {
        let light = Light::new(Lighting::Overexposure, 1.0, 7, 1, 1);
        let mut px = [128, 0, 255];
        light.apply(&mut px);
        assert_eq!(px, [229, 102, 255]);
    }
}
