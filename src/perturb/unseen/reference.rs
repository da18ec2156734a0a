//! CPU reference of the Unseen kernels (`shaders/unseen_*.wgsl`): whole-image loops over HWC
//! u8 images, written from the parameters in docs/perturbations.md (Unseen corruptions), with the kernels' f32 arithmetic and the
//! package's flooring.

use super::{Corruption, Params, STREAM_SNOW, UnseenSpec, ZoomAxis};
use crate::perturb::rng;

/// What a corruption reads besides the image: the image's fog map and the frost texels.
pub struct Inputs<'a> {
    pub fog: &'a [f32],
    pub frost: &'a [u32],
}

/// `src` (HWC u8, `height` x `width`) corrupted as `spec` says (unchanged without a kind).
pub fn corrupt(src: &[u8], height: usize, width: usize, spec: &UnseenSpec, inputs: &Inputs) -> Vec<u8> {
    let Some(corruption) = spec.corruption() else { return src.to_vec() };
    let params = Params::new(corruption, spec.severity, height, width).expect("a spec's severity is valid");
    let img = Image { data: src, height, width };
    match (corruption, &params) {
        (Corruption::Jpeg, Params::Jpeg { luma, chroma }) => jpeg(&img, luma, chroma),
        (Corruption::Pixelate, Params::Pixelate { cols, rows, col_taps, row_taps }) => {
            pixelate(&img, cols, rows, col_taps, row_taps)
        }
        (Corruption::Fog, Params::Fog { magnitude, .. }) => fog(&img, *magnitude, inputs.fog),
        (Corruption::Frost, Params::Frost { image, texture }) => frost(&img, *image, *texture, spec, inputs.frost),
        (Corruption::Snow, Params::Snow { .. }) => snow(&img, &params, spec),
        (Corruption::MotionBlur, Params::MotionBlur { weights }) => motion_blur(&img, weights, spec),
        (Corruption::ZoomBlur, Params::ZoomBlur { zooms }) => zoom_blur(&img, zooms),
        (Corruption::Rain, Params::Rain { .. }) => rain(&img, &params, spec.key),
        _ => unreachable!("Params::new gives each corruption its own parameters"),
    }
}

struct Image<'a> {
    data: &'a [u8],
    height: usize,
    width: usize,
}

impl Image<'_> {
    /// Value of channel c at (row, col), both clamped to the image.
    fn at(&self, row: i64, col: i64, c: usize) -> f32 {
        let r = row.clamp(0, self.height as i64 - 1) as usize;
        let q = col.clamp(0, self.width as i64 - 1) as usize;
        self.data[3 * (r * self.width + q) + c] as f32
    }
}

/// The package's cast to u8 of a value already clipped to [0, 255]: a floor.
fn floor_u8(v: f32) -> u8 {
    v.clamp(0.0, 255.0).floor() as u8
}

// ---- JPEG: a float port of libjpeg's baseline path at 4:2:0 ----

/// Orthonormal 8-point DCT-II basis, `[u][x]` = c(u) cos((2x + 1) u pi / 16) (the kernels read it
/// from the tables, so the GPU and the CPU use the same values).
pub fn dct_basis() -> [f32; 64] {
    std::array::from_fn(|i| {
        let (u, x) = (i / 8, i % 8);
        let c = if u == 0 { (1.0f64 / 8.0).sqrt() } else { (2.0f64 / 8.0).sqrt() };
        (c * ((2 * x + 1) as f64 * u as f64 * std::f64::consts::PI / 16.0).cos()) as f32
    })
}

/// libjpeg's fixed-point constants (16 fraction bits; `shaders/unseen_jpeg.wgsl` has them as
/// integers).
fn fix(x: f64) -> i32 {
    (x * 65536.0 + 0.5) as i32
}
const HALF: i32 = 1 << 15;

/// JFIF RGB -> YCbCr as libjpeg's `rgb_ycc_convert`.
pub fn rgb_to_ycc(r: i32, g: i32, b: i32) -> [i32; 3] {
    let offset = 128 << 16;
    [
        (fix(0.299) * r + fix(0.587) * g + fix(0.114) * b + HALF) >> 16,
        (-fix(0.16874) * r - fix(0.33126) * g + fix(0.5) * b + offset + HALF - 1) >> 16,
        (fix(0.5) * r - fix(0.41869) * g - fix(0.08131) * b + offset + HALF - 1) >> 16,
    ]
}

/// YCbCr -> RGB as libjpeg's `ycc_rgb_convert`, range-limited.
pub fn ycc_to_rgb(y: i32, cb: i32, cr: i32) -> [u8; 3] {
    let (cb, cr) = (cb - 128, cr - 128);
    let r = y + ((fix(1.402) * cr + HALF) >> 16);
    let g = y + ((-fix(0.34414) * cb - fix(0.71414) * cr + HALF) >> 16);
    let b = y + ((fix(1.772) * cb + HALF) >> 16);
    [r, g, b].map(|v| v.clamp(0, 255) as u8)
}

/// Code and decode one 8x8 block (values 0..255, natural order): DCT, quantisation rounding half
/// away from zero, dequantisation, inverse DCT, rounding and range limiting.
pub fn code_block(block: &[f32; 64], table: &[u32; 64], basis: &[f32; 64]) -> [f32; 64] {
    let mut rows = [0.0f32; 64];
    for y in 0..8 {
        for u in 0..8 {
            rows[y * 8 + u] = (0..8).map(|x| basis[u * 8 + x] * (block[y * 8 + x] - 128.0)).sum();
        }
    }
    let mut coef = [0.0f32; 64];
    for v in 0..8 {
        for u in 0..8 {
            let c: f32 = (0..8).map(|y| basis[v * 8 + y] * rows[y * 8 + u]).sum();
            let q = table[v * 8 + u] as f32;
            let level = (c.abs() / q + 0.5).floor() * c.signum();
            coef[v * 8 + u] = level * q;
        }
    }
    let mut cols = [0.0f32; 64];
    for y in 0..8 {
        for u in 0..8 {
            cols[y * 8 + u] = (0..8).map(|v| basis[v * 8 + y] * coef[v * 8 + u]).sum();
        }
    }
    std::array::from_fn(|i| {
        let (y, x) = (i / 8, i % 8);
        let s: f32 = (0..8).map(|u| basis[u * 8 + x] * cols[y * 8 + u]).sum();
        (s + 128.0 + 0.5).floor().clamp(0.0, 255.0)
    })
}

/// A plane of `h` x `w` values coded block by block, padded to whole blocks by replicating the
/// last row and column.
fn code_plane(plane: &[i32], h: usize, w: usize, table: &[u32; 64], basis: &[f32; 64]) -> Vec<i32> {
    let mut out = vec![0; h * w];
    for by in 0..h.div_ceil(8) {
        for bx in 0..w.div_ceil(8) {
            let block: [f32; 64] = std::array::from_fn(|i| {
                let y = (by * 8 + i / 8).min(h - 1);
                let x = (bx * 8 + i % 8).min(w - 1);
                plane[y * w + x] as f32
            });
            let coded = code_block(&block, table, basis);
            for (i, &v) in coded.iter().enumerate() {
                let (y, x) = (by * 8 + i / 8, bx * 8 + i % 8);
                if y < h && x < w {
                    out[y * w + x] = v as i32;
                }
            }
        }
    }
    out
}

/// libjpeg's h2v2 "fancy" upsampling of a `ch` x `cw` plane to `h` x `w`: triangle weights 3/4,
/// 1/4 on each axis, edges replicated, +8 and +7 biases alternating.
pub fn fancy_upsample(plane: &[i32], ch: usize, cw: usize, h: usize, w: usize) -> Vec<i32> {
    let at = |r: i64, c: usize| plane[r.clamp(0, ch as i64 - 1) as usize * cw + c];
    let mut out = vec![0; h * w];
    for y in 0..h {
        let r = (y / 2) as i64;
        let far = if y % 2 == 0 { r - 1 } else { r + 1 };
        let colsum = |c: usize| 3 * at(r, c) + at(far, c);
        for x in 0..w {
            let c = x / 2;
            out[y * w + x] = if x % 2 == 0 {
                if c == 0 { (colsum(0) * 4 + 8) >> 4 } else { (colsum(c) * 3 + colsum(c - 1) + 8) >> 4 }
            } else if c + 1 >= cw {
                (colsum(c) * 4 + 7) >> 4
            } else {
                (colsum(c) * 3 + colsum(c + 1) + 7) >> 4
            };
        }
    }
    out
}

fn jpeg(img: &Image, luma: &[u32; 64], chroma: &[u32; 64]) -> Vec<u8> {
    let (h, w) = (img.height, img.width);
    let basis = dct_basis();
    let ycc: Vec<[i32; 3]> =
        img.data.chunks_exact(3).map(|p| rgb_to_ycc(p[0] as i32, p[1] as i32, p[2] as i32)).collect();
    let (ch, cw) = (h.div_ceil(2), w.div_ceil(2));
    // 2x2 sums with a bias of 1, 2 alternating by column; odd edges replicate.
    let down = |k: usize| -> Vec<i32> {
        let mut out = vec![0; ch * cw];
        for r in 0..ch {
            for c in 0..cw {
                let mut sum = 1 + (c as i32 & 1);
                for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                    sum += ycc[(2 * r + dy).min(h - 1) * w + (2 * c + dx).min(w - 1)][k];
                }
                out[r * cw + c] = sum >> 2;
            }
        }
        out
    };
    let y: Vec<i32> = ycc.iter().map(|p| p[0]).collect();
    let y = code_plane(&y, h, w, luma, &basis);
    let [cb, cr] = [1, 2].map(|k| fancy_upsample(&code_plane(&down(k), ch, cw, chroma, &basis), ch, cw, h, w));
    (0..h * w).flat_map(|i| ycc_to_rgb(y[i], cb[i], cr[i])).collect()
}

// ---- Pixelate ----

/// Pillow's fixed-point convolution of one output sample: the rounded mean of its taps.
fn box_sample(taps: (u32, u32, u32), value: impl Fn(usize) -> u32) -> u32 {
    let (start, count, weight) = taps;
    let sum: u32 = (start..start + count).map(|j| value(j as usize) * weight).sum::<u32>() + (1 << 21);
    (sum >> 22).min(255)
}

fn pixelate(
    img: &Image,
    cols: &[u32],
    rows: &[u32],
    col_taps: &[(u32, u32, u32)],
    row_taps: &[(u32, u32, u32)],
) -> Vec<u8> {
    let (h, w, sw) = (img.height, img.width, col_taps.len());
    // Horizontal pass to 8 bits, then the vertical pass, then NEAREST back up.
    let mut narrow = vec![0u32; h * sw * 3];
    for y in 0..h {
        for (q, &taps) in col_taps.iter().enumerate() {
            for c in 0..3 {
                narrow[(y * sw + q) * 3 + c] = box_sample(taps, |j| img.data[3 * (y * w + j) + c] as u32);
            }
        }
    }
    let mut out = Vec::with_capacity(h * w * 3);
    for &r in rows {
        for &q in cols {
            let (r, q) = (r as usize, q as usize);
            for c in 0..3 {
                out.push(box_sample(row_taps[r], |i| narrow[(i * sw + q) * 3 + c]) as u8);
            }
        }
    }
    out
}

// ---- Fog, frost ----

fn fog(img: &Image, magnitude: f32, map: &[f32]) -> Vec<u8> {
    let max = img.data.iter().copied().max().unwrap_or(0) as f32 / 255.0;
    let scale = max / (max + magnitude);
    img.data
        .iter()
        .enumerate()
        .map(|(i, &v)| floor_u8(((v as f32 / 255.0 + magnitude * map[i / 3]) * scale).clamp(0.0, 1.0) * 255.0))
        .collect()
}

fn frost(img: &Image, weight: f32, texture: f32, spec: &UnseenSpec, texels: &[u32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(img.data.len());
    for y in 0..img.height {
        for x in 0..img.width {
            let t = texels[(spec.frost_offset + y as u32 * spec.frost_stride + x as u32) as usize];
            for c in 0..3 {
                let tc = ((t >> (8 * c)) & 255) as f32;
                out.push(floor_u8(weight * img.data[3 * (y * img.width + x) + c] as f32 + texture * tc));
            }
        }
    }
    out
}

// ---- Motion blur (of the image, and of snow's layer) ----

/// Offset of motion tap i: (ceil(i sin a - 0.5), ceil(i cos a - 0.5)).
pub fn motion_offset(i: usize, sin: f32, cos: f32) -> (i64, i64) {
    let i = i as f32;
    ((i * sin - 0.5).ceil() as i64, (i * cos - 0.5).ceil() as i64)
}

/// A motion trail: its tap weights and the sine and cosine of its angle.
struct Trail<'a> {
    weights: &'a [f32],
    sin: f32,
    cos: f32,
}

/// The package's one-sided motion blur of an `h` x `w` plane at (row, col), edges clamped.
fn motion_at(
    value: impl Fn(i64, i64) -> f32,
    (h, w): (usize, usize),
    (row, col): (usize, usize),
    trail: &Trail,
) -> f32 {
    let mut sum = 0.0f32;
    for (i, &k) in trail.weights.iter().enumerate() {
        let (oy, ox) = motion_offset(i, trail.sin, trail.cos);
        if oy.unsigned_abs() as usize >= h || ox.unsigned_abs() as usize >= w {
            break;
        }
        let r = (row as i64 + oy).clamp(0, h as i64 - 1);
        let c = (col as i64 + ox).clamp(0, w as i64 - 1);
        sum += k * value(r, c);
    }
    sum
}

fn motion_blur(img: &Image, weights: &[f32], spec: &UnseenSpec) -> Vec<u8> {
    let (h, w) = (img.height, img.width);
    let trail = Trail { weights, sin: spec.sin, cos: spec.cos };
    let mut out = Vec::with_capacity(img.data.len());
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                let v = motion_at(|r, q| img.at(r, q, c), (h, w), (y, x), &trail);
                out.push(floor_u8(v));
            }
        }
    }
    out
}

// ---- Zoom blur, and the zoom of snow's layer ----

/// scipy's order-1 zoom of a window at output (row, col): bilinear, align-corners.
fn zoomed(value: impl Fn(usize, usize) -> f32, rows: &ZoomAxis, cols: &ZoomAxis, row: usize, col: usize) -> f32 {
    let axis = |a: &ZoomAxis, o: usize| {
        let p = o as f32 * a.step;
        let i0 = (p.floor() as u32).min(a.len - 1);
        let i1 = (i0 + 1).min(a.len - 1);
        (a.start + i0, a.start + i1, p - i0 as f32)
    };
    let (r0, r1, fr) = axis(rows, row);
    let (c0, c1, fc) = axis(cols, col);
    let top = value(r0 as usize, c0 as usize) * (1.0 - fc) + value(r0 as usize, c1 as usize) * fc;
    let bottom = value(r1 as usize, c0 as usize) * (1.0 - fc) + value(r1 as usize, c1 as usize) * fc;
    top * (1.0 - fr) + bottom * fr
}

fn zoom_blur(img: &Image, zooms: &[(ZoomAxis, ZoomAxis)]) -> Vec<u8> {
    let (h, w) = (img.height, img.width);
    let mut out = Vec::with_capacity(img.data.len());
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                let mut sum = img.at(y as i64, x as i64, c) / 255.0;
                for (rows, cols) in zooms {
                    sum += zoomed(|r, q| img.at(r as i64, q as i64, c) / 255.0, rows, cols, y, x);
                }
                out.push(floor_u8((sum / (zooms.len() + 1) as f32).clamp(0.0, 1.0) * 255.0));
            }
        }
    }
    out
}

// ---- Snow ----

/// Snow's noise at window (row, col): N(mean, sd) from the image's key.
pub fn snow_noise(key: u32, row: u32, col: u32, window_cols: u32, mean: f32, sd: f32) -> f32 {
    mean + sd * rng::gaussian(rng::rng_key(key, STREAM_SNOW, row * window_cols + col))
}

fn snow(img: &Image, params: &Params, spec: &UnseenSpec) -> Vec<u8> {
    let Params::Snow { mean, sd, threshold, keep, rows, cols, weights } = params else { unreachable!() };
    let (n0, n1) = (rows.zoomed as usize, cols.zoomed as usize);
    let noise =
        |r: usize, c: usize| snow_noise(spec.key, r as u32 - rows.start, c as u32 - cols.start, cols.len, *mean, *sd);
    let layer: Vec<f32> = (0..n0 * n1)
        .map(|i| {
            let v = zoomed(noise, rows, cols, i / n1, i % n1);
            if v < *threshold { 0.0 } else { v.min(1.0) }
        })
        .collect();
    let (h, w) = (img.height, img.width);
    let trail = Trail { weights, sin: spec.sin, cos: spec.cos };
    let flakes = |y: usize, x: usize| {
        let v = motion_at(|r, q| layer[r as usize * n1 + q as usize], (n0, n1), (y, x), &trail);
        (255.0 * v).round_ties_even() / 255.0
    };
    let mut out = Vec::with_capacity(img.data.len());
    for y in 0..h {
        for x in 0..w {
            let s = flakes(y, x) + flakes(h - 1 - y, w - 1 - x);
            let px = [0, 1, 2].map(|c| img.at(y as i64, x as i64, c) / 255.0);
            let grey = 0.299 * px[0] + 0.587 * px[1] + 0.114 * px[2];
            for v in px {
                let blended = keep * v + (1.0 - keep) * v.max(1.5 * grey + 0.5);
                out.push(floor_u8((blended + s).clamp(0.0, 1.0) * 255.0));
            }
        }
    }
    out
}

// ---- Rain (the spec's own definition) ----

/// The rain hash of (seed, k, row, col): pcg(pcg(pcg(pcg(seed) ^ k) ^ row) ^ col).
pub fn rain_key(seed: u32, k: u32, row: i32, col: i32) -> u32 {
    rng::pcg_hash(rng::pcg_hash(rng::pcg_hash(rng::pcg_hash(seed) ^ k) ^ row as u32) ^ col as u32)
}

/// An image's streak slope in 1/256 px per row, in [-bound, bound].
pub fn rain_slope(seed: u32, bound: i32) -> i32 {
    (((rain_key(seed, 0, 0, 0) >> 8) * (2 * bound as u32 + 1)) >> 24) as i32 - bound
}

/// The streak value at (row, col) before the side blur: the brightest drop of the last `length`
/// rows along the slope.
pub fn rain_streak(seed: u32, p24: u32, length: u32, slope: i32, row: i32, col: i32) -> f32 {
    let mut best = 0.0f32;
    for t in 0..length as i32 {
        let (r, c) = (row - t, col - ((t * slope + 128) >> 8));
        if (rain_key(seed, 1, r, c) >> 8) < p24 {
            let v = (153 + ((rain_key(seed, 2, r, c) >> 24) * 102) / 255) as f32 / 255.0;
            best = best.max(v);
        }
    }
    best
}

fn rain(img: &Image, params: &Params, seed: u32) -> Vec<u8> {
    let Params::Rain { p24, length, slope, alpha, side, haze, scene_blur } = *params else { unreachable!() };
    let slope = rain_slope(seed, slope);
    let (h, w) = (img.height, img.width);
    let mut out = Vec::with_capacity(img.data.len());
    for y in 0..h as i32 {
        for x in 0..w as i32 {
            let streak = |dx: i32| rain_streak(seed, p24, length, slope, y, x + dx);
            let sb = side * streak(-1) + (1.0 - 2.0 * side) * streak(0) + side * streak(1);
            for c in 0..3 {
                let v = img.at(y as i64, x as i64, c) / 255.0;
                let mut boxed = 0.0f32;
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        boxed += img.at((y + dy) as i64, (x + dx) as i64, c) / 255.0;
                    }
                }
                let base = (1.0 - scene_blur) * v + scene_blur * (boxed / 9.0);
                let base = (1.0 - haze) * base + haze * super::RAIN_VEIL;
                let wet = base * (1.0 - alpha * sb) + alpha * sb * super::RAIN_COLOUR;
                out.push((wet.clamp(0.0, 1.0) * 255.0 + 0.5).floor() as u8);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perturb::unseen::{Tables, frost};

    #[test]
    fn rain_matches_the_spec_test_vectors() {
        let pcg: Vec<u32> = (0..4).map(rng::pcg_hash).collect();
        assert_eq!(pcg, [0x07bb2fe2, 0xa8beea3c, 0x7a7ecc88, 0x7f0ef6bc]);
        assert_eq!(rain_key(7, 1, -1, 5), 0xaf806f1f);
        let mut slopes = Vec::new();
        let mut lit = Vec::new();
        for s in 1..=5 {
            let Params::Rain { p24, length, slope, .. } = Params::new(Corruption::Rain, s, 66, 200).unwrap() else {
                unreachable!()
            };
            let slope = rain_slope(7, slope);
            slopes.push(slope);
            let count = (0..66)
                .flat_map(|y| (0..200).map(move |x| (y, x)))
                .filter(|&(y, x)| rain_streak(7, p24, length, slope, y, x) > 0.0)
                .count();
            lit.push(count);
        }
        assert_eq!(slopes, [5, 7, 8, 10, 11]);
        assert_eq!(lit, [408, 748, 1441, 2143, 3338]);
        let grey = vec![128u8; 66 * 200 * 3];
        let tables = Tables::new(66, 200).unwrap();
        let spec = UnseenSpec::draw(Corruption::Rain, 3, 7, &tables, &frost::Textures::empty());
        let out = corrupt(&grey, 66, 200, &spec, &Inputs { fog: &[], frost: &[] });
        assert_eq!(out.iter().map(|&v| v as u64).sum::<u64>(), 5_098_119);
    }

    /// JPEG of a flat grey image is exact: flat out, each value DC's quantisation by hand
    /// (chroma is exactly 128, so no colour appears); an 8x8 DCT basis image comes back within
    /// half a quantisation step.
    #[test]
    fn jpeg_keeps_flat_images_and_round_trips_a_basis_image() {
        let Params::Jpeg { luma, chroma } = Params::new(Corruption::Jpeg, 5, 16, 16).unwrap() else { unreachable!() };
        for v in [0u8, 37, 128, 200, 255] {
            let flat = vec![v; 16 * 16 * 3];
            let img = Image { data: &flat, height: 16, width: 16 };
            let out = jpeg(&img, &luma, &chroma);
            let q = luma[0] as f64;
            let dc = 8.0 * (v as f64 - 128.0);
            let level = (dc.abs() / q + 0.5).floor() * dc.signum();
            let want = (level * q / 8.0 + 128.5).floor().clamp(0.0, 255.0) as u8;
            assert!(out.iter().all(|&o| o == want), "flat {v}: want {want}, got {:?}", &out[..6]);
        }
        let basis = dct_basis();
        // Basis (u, v) = (1, 2) at amplitude 8 q: quantises exactly, so it comes back to the
        // rounding of the inverse transform.
        let q = luma[2 * 8 + 1] as f32;
        let block: [f32; 64] = std::array::from_fn(|i| {
            let (y, x) = (i / 8, i % 8);
            128.0 + 8.0 * q * basis[8 + x] * basis[2 * 8 + y]
        });
        let rounded = block.map(|v| v.round().clamp(0.0, 255.0));
        let coded = code_block(&rounded, &luma, &basis);
        let worst = coded.iter().zip(&block).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(worst <= q / 2.0, "basis image off by {worst} (step {q})");
    }

    #[test]
    fn ycc_round_trip_is_within_a_level() {
        for (r, g, b) in [(0, 0, 0), (255, 255, 255), (200, 30, 90), (12, 240, 77)] {
            let [y, cb, cr] = rgb_to_ycc(r, g, b);
            let back = ycc_to_rgb(y, cb, cr);
            for (got, want) in back.iter().zip([r, g, b]) {
                assert!((*got as i32 - want).abs() <= 1, "{:?} -> {back:?}", (r, g, b));
            }
        }
    }
}
