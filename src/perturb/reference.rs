//! CPU reference of the three GPU perturbation passes (`shaders/perturb_*.wgsl`), image by
//! image, in the same order and with the same rounding.

use super::colour::{hsv_to_rgb, rgb_to_hsv};
use super::light::{Light, Lighting};
use super::{Spec, rng};

fn shift(v: i32, amount: f32, target: f32) -> i32 {
    ((1.0 - amount) * v as f32 + amount * target).round_ties_even().clamp(0.0, 255.0) as i32
}

/// Pass 1: channel shifts on RGB, then on 8-bit HSV (only when an HSV shift applies).
pub fn colour(src: &[u8], spec: &Spec) -> Vec<f32> {
    let a = &spec.amount;
    let t = &spec.target;
    let mut out = Vec::with_capacity(src.len());
    for px in src.chunks_exact(3) {
        let mut rgb = [0, 1, 2].map(|c| shift(px[c] as i32, a[c], t[c]));
        if a[3] > 0.0 || a[4] > 0.0 || a[5] > 0.0 {
            let [h, s, v] = rgb_to_hsv(rgb);
            let h = ((1.0 - a[3]) * h as f32 + a[3] * t[3]).round_ties_even().clamp(0.0, 180.0) as i32;
            rgb = hsv_to_rgb([h, shift(s, a[4], t[4]), shift(v, a[5], t[5])]);
        }
        out.extend(rgb.map(|c| c as f32));
    }
    out
}

/// OpenCV's BORDER_REFLECT_101, repeated for offsets wider than the image.
pub fn reflect101(p: i32, len: i32) -> i32 {
    if len == 1 {
        return 0;
    }
    let mut q = p;
    while q < 0 || q >= len {
        q = if q < 0 { -q } else { 2 * len - 2 - q };
    }
    q
}

/// Passes 2a/2b: one axis of the separable Gaussian blur of an HWC f32 image.
pub fn blur_axis(src: &[f32], height: usize, width: usize, k: u32, vertical: bool) -> Vec<f32> {
    if k <= 1 {
        return src.to_vec();
    }
    let sigma = 0.3 * ((k - 1) as f32 * 0.5 - 1.0) + 0.8;
    let scale = -0.5 / (sigma * sigma);
    let half = (k / 2) as i32;
    let mut out = vec![0.0; src.len()];
    for y in 0..height as i32 {
        for x in 0..width as i32 {
            let (at, len) = if vertical { (y, height as i32) } else { (x, width as i32) };
            let mut sum = [0.0f32; 3];
            let mut total = 0.0f32;
            for j in -half..=half {
                let w = (scale * (j * j) as f32).exp();
                let q = reflect101(at + j, len);
                let p = if vertical { q as usize * width + x as usize } else { y as usize * width + q as usize };
                for c in 0..3 {
                    sum[c] += w * src[3 * p + c];
                }
                total += w;
            }
            let o = 3 * (y as usize * width + x as usize);
            for c in 0..3 {
                out[o + c] = sum[c] / total;
            }
        }
    }
    out
}

/// The rounded, noisy source value at (x, y), black outside the image.
fn noisy(blurred: &[f32], height: usize, width: usize, x: i32, y: i32, c: usize, spec: &Spec) -> f32 {
    if x < 0 || y < 0 || x >= width as i32 || y >= height as i32 {
        return 0.0;
    }
    let p = y as usize * width + x as usize;
    let v = blurred[3 * p + c].round_ties_even().clamp(0.0, 255.0);
    if spec.noise_sigma <= 0.0 {
        return v;
    }
    let n = rng::gaussian(rng::rng_key(spec.noise_key, (3 * p + c) as u32, rng::STREAM_NOISE));
    (v + spec.noise_sigma * n).round_ties_even().clamp(0.0, 255.0)
}

/// Pass 3: noise, then radial distortion, then the lighting change; returns HWC values 0..255.
pub fn finish(blurred: &[f32], height: usize, width: usize, spec: &Spec) -> Vec<u8> {
    let mut out = Vec::with_capacity(blurred.len());
    let mix = |a: f32, b: f32, t: f32| a * (1.0 - t) + b * t;
    for y in 0..height {
        for x in 0..width {
            for c in 0..3 {
                let v = if spec.distort <= 0.0 {
                    noisy(blurred, height, width, x as i32, y as i32, c, spec)
                } else {
                    let f = 1000.0f32;
                    let (cx, cy) = (width as f32 * 0.5, height as f32 * 0.5);
                    let (nx, ny) = ((x as f32 - cx) / f, (y as f32 - cy) / f);
                    let r2 = nx * nx + ny * ny;
                    let radial = 1.0 + spec.distort * r2 + spec.distort * r2 * r2;
                    let (sx, sy) = (cx + f * nx * radial, cy + f * ny * radial);
                    let (x0, y0) = (sx.floor(), sy.floor());
                    let (fx, fy) = (sx - x0, sy - y0);
                    let ix = x0.clamp(-2.0, width as f32 + 1.0) as i32;
                    let iy = y0.clamp(-2.0, height as f32 + 1.0) as i32;
                    let at = |dx: i32, dy: i32| noisy(blurred, height, width, ix + dx, iy + dy, c, spec);
                    let top = mix(at(0, 0), at(1, 0), fx);
                    let bottom = mix(at(0, 1), at(1, 1), fx);
                    mix(top, bottom, fy).round_ties_even().clamp(0.0, 255.0)
                };
                out.push(v as u8);
            }
        }
    }
    if let Some(lighting) = Lighting::of_kind(spec.light) {
        Light::new(lighting, spec.light_level, spec.noise_key, height, width).apply(&mut out);
    }
    out
}

/// The whole pipeline on one HWC RGB u8 image.
pub fn perturb(src: &[u8], height: usize, width: usize, spec: &Spec) -> Vec<u8> {
    let shifted = colour(src, spec);
    let horizontal = blur_axis(&shifted, height, width, spec.blur_k, false);
    let blurred = blur_axis(&horizontal, height, width, spec.blur_k, true);
    finish(&blurred, height, width, spec)
}
