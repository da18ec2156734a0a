//! The Unseen suite (docs/method.md, Perturbations; every parameter in docs/perturbations.md): seven ImageNet-C corruptions as the
//! `imagecorruptions` package computes them at the image's size, plus rain, each at severities
//! 1..=5. No method trains on them.
//!
//! Everything that depends only on (corruption, severity, image size) is a [`Params`] value,
//! computed here once: the CPU reference ([`reference`](mod@reference)) reads it as a struct, the GPU kernels
//! (`shaders/unseen_*.wgsl`) as words of the tables buffer ([`Tables`]). What is drawn per image
//! (motion and snow angles, frost crops, fog maps) comes from the counter RNG keyed by the
//! image's key, so the GPU and the CPU see the same draws and every evaluation repeats.

pub mod frost;
pub mod reference;

use std::collections::HashMap;

use super::rng;
use crate::error::{Error, Result};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Corruption {
    Jpeg,
    Pixelate,
    Fog,
    Frost,
    Snow,
    MotionBlur,
    ZoomBlur,
    Rain,
}

/// Severities a corruption takes.
pub const SEVERITIES: std::ops::RangeInclusive<u32> = 1..=5;

impl Corruption {
    pub const ALL: [Corruption; 8] = [
        Corruption::Jpeg,
        Corruption::Pixelate,
        Corruption::Fog,
        Corruption::Frost,
        Corruption::Snow,
        Corruption::MotionBlur,
        Corruption::ZoomBlur,
        Corruption::Rain,
    ];
    /// The paper's Unseen suite (rain is a category of its own).
    pub const UNSEEN: [Corruption; 7] = [
        Corruption::Jpeg,
        Corruption::Pixelate,
        Corruption::Fog,
        Corruption::Frost,
        Corruption::Snow,
        Corruption::MotionBlur,
        Corruption::ZoomBlur,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Corruption::Jpeg => "jpeg",
            Corruption::Pixelate => "pixelate",
            Corruption::Fog => "fog",
            Corruption::Frost => "frost",
            Corruption::Snow => "snow",
            Corruption::MotionBlur => "motion_blur",
            Corruption::ZoomBlur => "zoom_blur",
            Corruption::Rain => "rain",
        }
    }

    pub fn by_name(name: &str) -> Option<Corruption> {
        Corruption::ALL.into_iter().find(|c| c.name() == name)
    }

    /// Its number in a GPU spec (`KIND_*` in `shaders/lib/unseen.wgsl`; 0 is no corruption).
    pub fn kind(self) -> u32 {
        Corruption::ALL.iter().position(|&c| c == self).expect("every corruption is in ALL") as u32 + 1
    }

    fn of_kind(kind: u32) -> Option<Corruption> {
        Corruption::ALL.get((kind as usize).checked_sub(1)?).copied()
    }
}

pub fn check_severity(severity: u32) -> Result<()> {
    if !SEVERITIES.contains(&severity) {
        return Err(Error::invalid(format!("severity {severity} is not one of 1, 2, 3, 4, 5")));
    }
    Ok(())
}

/// JPEG quality per severity.
const JPEG_QUALITY: [u32; 5] = [25, 18, 15, 10, 7];
/// Pixelate: the small image's size as a fraction of the image's.
const PIXELATE: [f64; 5] = [0.6, 0.5, 0.4, 0.3, 0.25];
/// Fog: (magnitude, decay of the plasma fractal).
const FOG: [(f64, f64); 5] = [(1.5, 2.0), (2.0, 2.0), (2.5, 1.7), (2.5, 1.5), (3.0, 1.4)];
/// Frost: (weight of the image, weight of the texture).
const FROST: [(f32, f32); 5] = [(1.0, 0.4), (0.8, 0.6), (0.7, 0.7), (0.65, 0.7), (0.6, 0.75)];
/// Snow: (noise mean, noise sd, zoom, threshold, blur radius, blur sigma, weight of the image).
const SNOW: [(f32, f32, f64, f32, usize, f64, f32); 5] = [
    (0.1, 0.3, 3.0, 0.5, 10, 4.0, 0.8),
    (0.2, 0.3, 2.0, 0.5, 12, 4.0, 0.7),
    (0.55, 0.3, 4.0, 0.9, 12, 8.0, 0.7),
    (0.55, 0.3, 4.5, 0.85, 12, 8.0, 0.65),
    (0.55, 0.3, 2.5, 0.85, 12, 12.0, 0.55),
];
/// Motion blur: (radius, sigma).
const MOTION: [(usize, f64); 5] = [(10, 3.0), (15, 5.0), (15, 8.0), (15, 12.0), (20, 15.0)];
/// Zoom blur: (zoom factors, step) of numpy's `arange(1, stop, step)` (the counts as it makes them).
const ZOOM: [(usize, f64); 5] = [(12, 0.01), (16, 0.01), (11, 0.02), (13, 0.02), (11, 0.03)];
/// Rain: (drop probability in 2^-24, streak length, slope bound in 1/256 px per row, streak
/// opacity, streak side blur, haze, scene blur).
const RAIN: [(u32, u32, i32, f32, f32, f32, f32); 5] = [
    (67109, 8, 45, 0.50, 0.10, 0.05, 0.00),
    (100663, 10, 54, 0.55, 0.15, 0.08, 0.25),
    (150995, 13, 69, 0.60, 0.20, 0.12, 0.50),
    (201327, 16, 83, 0.70, 0.20, 0.16, 0.75),
    (268435, 20, 93, 0.80, 0.25, 0.20, 1.00),
];
/// Rain's veil grey and streak colour.
const RAIN_VEIL: f32 = 0.35;
const RAIN_COLOUR: f32 = 0.90;

/// The IJG Annex K base quantisation tables, natural order.
const LUMA_BASE: [u32; 64] = [
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56, 14, 17, 22, 29, 51,
    87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92, 49, 64, 78, 87, 103, 121, 120, 101,
    72, 92, 95, 98, 112, 100, 103, 99,
];
const CHROMA_BASE: [u32; 64] = [
    17, 18, 24, 47, 99, 99, 99, 99, 18, 21, 26, 66, 99, 99, 99, 99, 24, 26, 56, 99, 99, 99, 99, 99, 47, 66, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99,
];

/// libjpeg's quantisation table at `quality` (`jpeg_quality_scaling`, baseline: at most 255).
pub fn quant_table(base: &[u32; 64], quality: u32) -> [u32; 64] {
    let scale = if quality < 50 { 5000 / quality } else { 200 - 2 * quality };
    base.map(|b| ((b * scale + 50) / 100).clamp(1, 255))
}

/// One axis of Pillow's BOX reduction from `n_in` to `n_out` samples: per output sample, the
/// first input tap, the tap count and the 22-bit fixed-point weight of each tap. Input j counts
/// iff j + 0.5 lies in (c - s/2, c + s/2] around the output's centre c = (o + 0.5) s: not an area
/// average.
pub fn box_taps(n_in: usize, n_out: usize) -> Vec<(u32, u32, u32)> {
    let scale = n_in as f64 / n_out as f64;
    let support = 0.5 * scale.max(1.0);
    (0..n_out)
        .map(|o| {
            let centre = (o as f64 + 0.5) * scale;
            let lo = ((centre - support + 0.5) as i64).max(0) as usize;
            let hi = ((centre + support + 0.5) as i64).min(n_in as i64) as usize;
            let taps: Vec<usize> = (lo..hi)
                .filter(|&j| {
                    let t = (j as f64 - centre + 0.5) / scale.max(1.0);
                    t > -0.5 && t <= 0.5
                })
                .collect();
            let count = taps.len().max(1) as u32;
            let weight = (0.5 + (1.0 / count as f64) * (1u64 << 22) as f64) as u32;
            (taps.first().copied().unwrap_or(lo) as u32, count, weight)
        })
        .collect()
}

/// Pillow's NEAREST enlargement from `n_small` to `n_big`: the source index of every output,
/// accumulated in f64 as Pillow does (the closed form floor((o + 0.5) s) differs in places).
pub fn nearest_indices(n_small: usize, n_big: usize) -> Vec<u32> {
    let step = n_small as f64 / n_big as f64;
    let mut acc = step / 2.0;
    (0..n_big)
        .map(|_| {
            let i = (acc as usize).min(n_small - 1) as u32;
            acc += step;
            i
        })
        .collect()
}

/// One axis of `clipped_zoom` at factor z over `n` samples: (window length ch, window start t,
/// zoomed length m). Output o samples the window at o (ch - 1)/(m - 1) (scipy's align-corners
/// linear zoom); the result's first n samples are kept.
pub fn zoom_axis(n: usize, z: f64) -> (usize, usize, usize) {
    let ch = (n as f64 / z).ceil() as usize;
    let t = (n - ch) / 2;
    let m = (ch as f64 * z).round_ties_even() as usize;
    (ch, t, m)
}

/// A zoomed window on one axis: source position of output o is `start + o * step`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ZoomAxis {
    pub start: u32,
    pub len: u32,
    pub zoomed: u32,
    pub step: f32,
}

impl ZoomAxis {
    fn new(n: usize, z: f64) -> ZoomAxis {
        let (ch, t, m) = zoom_axis(n, z);
        let step = if m > 1 { (ch as f64 - 1.0) / (m as f64 - 1.0) } else { 0.0 };
        ZoomAxis { start: t as u32, len: ch as u32, zoomed: m as u32, step: step as f32 }
    }
}

/// The one-sided Gaussian taps of the package's motion blur: exp(-i^2 / 2 sigma^2) normalised,
/// i = 0 ..= 2 radius.
pub fn motion_weights(radius: usize, sigma: f64) -> Vec<f32> {
    let raw: Vec<f64> = (0..=2 * radius).map(|i| (-((i * i) as f64) / (2.0 * sigma * sigma)).exp()).collect();
    let sum: f64 = raw.iter().sum();
    raw.iter().map(|w| (w / sum) as f32).collect()
}

/// Everything a corruption at a severity needs for images of one size.
#[derive(Clone, Debug, PartialEq)]
pub enum Params {
    /// The quantisation tables (boxed: the other variants are a few words).
    Jpeg {
        luma: Box<[u32; 64]>,
        chroma: Box<[u32; 64]>,
    },
    /// Small size, the small column/row of every output column/row, and the BOX taps per small
    /// column/row.
    Pixelate {
        cols: Vec<u32>,
        rows: Vec<u32>,
        col_taps: Vec<(u32, u32, u32)>,
        row_taps: Vec<(u32, u32, u32)>,
    },
    Fog {
        magnitude: f32,
        decay: f64,
    },
    Frost {
        image: f32,
        texture: f32,
    },
    Snow {
        mean: f32,
        sd: f32,
        threshold: f32,
        keep: f32,
        rows: ZoomAxis,
        cols: ZoomAxis,
        weights: Vec<f32>,
    },
    MotionBlur {
        weights: Vec<f32>,
    },
    ZoomBlur {
        zooms: Vec<(ZoomAxis, ZoomAxis)>,
    },
    Rain {
        p24: u32,
        length: u32,
        slope: i32,
        alpha: f32,
        side: f32,
        haze: f32,
        scene_blur: f32,
    },
}

impl Params {
    pub fn new(corruption: Corruption, severity: u32, height: usize, width: usize) -> Result<Params> {
        check_severity(severity)?;
        let s = severity as usize - 1;
        Ok(match corruption {
            Corruption::Jpeg => Params::Jpeg {
                luma: Box::new(quant_table(&LUMA_BASE, JPEG_QUALITY[s])),
                chroma: Box::new(quant_table(&CHROMA_BASE, JPEG_QUALITY[s])),
            },
            Corruption::Pixelate => {
                let small = |n: usize| ((n as f64 * PIXELATE[s]) as usize).max(1);
                let (sw, sh) = (small(width), small(height));
                Params::Pixelate {
                    cols: nearest_indices(sw, width),
                    rows: nearest_indices(sh, height),
                    col_taps: box_taps(width, sw),
                    row_taps: box_taps(height, sh),
                }
            }
            Corruption::Fog => Params::Fog { magnitude: FOG[s].0 as f32, decay: FOG[s].1 },
            Corruption::Frost => Params::Frost { image: FROST[s].0, texture: FROST[s].1 },
            Corruption::Snow => {
                let (mean, sd, zoom, threshold, radius, sigma, keep) = SNOW[s];
                Params::Snow {
                    mean,
                    sd,
                    threshold,
                    keep,
                    rows: ZoomAxis::new(height, zoom),
                    cols: ZoomAxis::new(width, zoom),
                    weights: motion_weights(radius, sigma),
                }
            }
            Corruption::MotionBlur => Params::MotionBlur { weights: motion_weights(MOTION[s].0, MOTION[s].1) },
            Corruption::ZoomBlur => {
                let (count, step) = ZOOM[s];
                let zooms = (0..count)
                    .map(|i| {
                        let z = 1.0 + i as f64 * step;
                        (ZoomAxis::new(height, z), ZoomAxis::new(width, z))
                    })
                    .collect();
                Params::ZoomBlur { zooms }
            }
            Corruption::Rain => {
                let (p24, length, slope, alpha, side, haze, scene_blur) = RAIN[s];
                Params::Rain { p24, length, slope, alpha, side, haze, scene_blur }
            }
        })
    }

    /// As words of the tables buffer, laid out as each `shaders/unseen_*.wgsl` reads them.
    pub fn words(&self) -> Vec<u32> {
        let f = f32::to_bits;
        let axis = |a: &ZoomAxis| [a.start, a.len, a.zoomed, f(a.step)];
        match self {
            Params::Jpeg { luma, chroma } => {
                let basis = reference::dct_basis().map(f);
                [luma.as_slice(), chroma.as_slice(), basis.as_slice()].concat()
            }
            Params::Pixelate { cols, rows, col_taps, row_taps } => {
                let mut w = vec![col_taps.len() as u32, row_taps.len() as u32];
                w.extend(cols);
                w.extend(rows);
                for &(start, count, weight) in col_taps.iter().chain(row_taps) {
                    w.extend([start, count, weight]);
                }
                w
            }
            Params::Fog { magnitude, .. } => vec![f(*magnitude)],
            Params::Frost { image, texture } => vec![f(*image), f(*texture)],
            Params::Snow { mean, sd, threshold, keep, rows, cols, weights } => {
                let mut w = vec![f(*mean), f(*sd), f(*threshold), f(*keep)];
                w.extend(axis(rows));
                w.extend(axis(cols));
                w.push(weights.len() as u32);
                w.extend(weights.iter().map(|&x| f(x)));
                w
            }
            Params::MotionBlur { weights } => {
                std::iter::once(weights.len() as u32).chain(weights.iter().map(|&x| f(x))).collect()
            }
            Params::ZoomBlur { zooms } => {
                let mut w = vec![zooms.len() as u32];
                for (r, c) in zooms {
                    w.extend(axis(r));
                    w.extend(axis(c));
                }
                w
            }
            Params::Rain { p24, length, slope, alpha, side, haze, scene_blur } => vec![
                *p24,
                *length,
                *slope as u32,
                f(*alpha),
                f(*side),
                f(*haze),
                f(*scene_blur),
                f(RAIN_VEIL),
                f(RAIN_COLOUR),
            ],
        }
    }
}

/// The largest snow layer (rows, cols) at this size over all severities.
pub fn snow_layer_size(height: usize, width: usize) -> (usize, usize) {
    SEVERITIES.fold((height, width), |(r, c), s| match Params::new(Corruption::Snow, s, height, width) {
        Ok(Params::Snow { rows, cols, .. }) => (r.max(rows.zoomed as usize), c.max(cols.zoomed as usize)),
        _ => (r, c),
    })
}

/// f32 words of GPU scratch per image: JPEG's decoded planes or snow's layer.
pub fn scratch_words(height: usize, width: usize) -> usize {
    let planes = height * width + 2 * height.div_ceil(2) * width.div_ceil(2);
    let (r, c) = snow_layer_size(height, width);
    planes.max(r * c)
}

/// Every (corruption, severity)'s [`Params`] for one image size, and their words in one buffer.
#[derive(Clone, Debug)]
pub struct Tables {
    pub height: usize,
    pub width: usize,
    pub words: Vec<u32>,
    offsets: HashMap<(Corruption, u32), u32>,
}

impl Tables {
    pub fn new(height: usize, width: usize) -> Result<Tables> {
        if height < 8 || width < 8 {
            return Err(Error::invalid(format!(
                "the Unseen corruptions need images of 8x8 at least, not {height}x{width}"
            )));
        }
        let mut words = Vec::new();
        let mut offsets = HashMap::new();
        for c in Corruption::ALL {
            for s in SEVERITIES {
                offsets.insert((c, s), words.len() as u32);
                words.extend(Params::new(c, s, height, width)?.words());
            }
        }
        Ok(Tables { height, width, words, offsets })
    }

    pub fn offset(&self, corruption: Corruption, severity: u32) -> u32 {
        self.offsets[&(corruption, severity)]
    }
}

/// Per-image parameters, laid out as `Unseen` in `shaders/lib/unseen.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct UnseenSpec {
    /// [`Corruption::kind`], or 0: the image passes unchanged.
    pub kind: u32,
    pub severity: u32,
    /// The image's key: snow's noise, rain's drops.
    pub key: u32,
    /// Offset of the corruption's [`Params`] in the tables buffer.
    pub table: u32,
    /// Motion (of the image, or of snow's layer): sine and cosine of the angle.
    pub sin: f32,
    pub cos: f32,
    /// Frost: the texel of the crop's top-left corner, and the texture's row stride.
    pub frost_offset: u32,
    pub frost_stride: u32,
}

pub const UNSEEN_SPEC_WORDS: usize = std::mem::size_of::<UnseenSpec>() / 4;

const STREAM_ANGLE: u32 = 0x616e_676c;
const STREAM_FROST: u32 = 0x6672_6f73;
const STREAM_FOG: u32 = 0x666f_6721;
/// Stream of snow's normals (`snow_layer` in `shaders/unseen_snow.wgsl` has the same).
pub const STREAM_SNOW: u32 = 0x736e_6f77;

impl UnseenSpec {
    pub const NONE: UnseenSpec =
        UnseenSpec { kind: 0, severity: 0, key: 0, table: 0, sin: 0.0, cos: 0.0, frost_offset: 0, frost_stride: 0 };

    /// Image `key`'s spec for `corruption` at `severity`, with its draws: the motion angle
    /// U(-45°, 45°), snow's U(-135°, -45°), frost's texture (uniform over the five) and crop.
    pub fn draw(
        corruption: Corruption,
        severity: u32,
        key: u32,
        tables: &Tables,
        textures: &frost::Textures,
    ) -> UnseenSpec {
        let uniform = |i: u32| rng::uniform(rng::rng_key(key, STREAM_ANGLE, i)) as f64;
        let angle = match corruption {
            Corruption::MotionBlur => -45.0 + 90.0 * uniform(0),
            Corruption::Snow => -135.0 + 90.0 * uniform(0),
            _ => 0.0,
        }
        .to_radians();
        let (frost_offset, frost_stride) = if corruption == Corruption::Frost {
            textures.crop(tables.height, tables.width, |i| rng::pcg_hash(rng::rng_key(key, STREAM_FROST, i)))
        } else {
            (0, 0)
        };
        UnseenSpec {
            kind: corruption.kind(),
            severity,
            key,
            table: tables.offset(corruption, severity),
            sin: angle.sin() as f32,
            cos: angle.cos() as f32,
            frost_offset,
            frost_stride,
        }
    }

    pub fn corruption(&self) -> Option<Corruption> {
        Corruption::of_kind(self.kind)
    }

    pub fn words(specs: &[UnseenSpec]) -> Vec<u32> {
        bytemuck::cast_slice(specs).to_vec()
    }
}

/// The diamond-square plasma fractal of ImageNet-C's fog on an `size` x `size` torus (`size` a
/// power of two): noise amplitude w^2 with w = 100, divided by `decay` per octave; normalised to
/// [0, 1] over the whole map. Draws in the package's order (squares, top, left diamonds; row-major
/// per level) from `uniform`, each U[0, 1).
pub fn plasma(size: usize, decay: f64, mut uniform: impl FnMut() -> f64) -> Vec<f64> {
    let n = size;
    let mut a = vec![0.0f64; n * n];
    let at = |r: usize, c: usize| (r % n) * n + (c % n);
    let mut step = n;
    let mut wibble = 100.0f64;
    while step >= 2 {
        let h = step / 2;
        let mut noise = |mean: f64| mean / 4.0 + wibble * (-wibble + 2.0 * wibble * uniform());
        for r in (h..n).step_by(step) {
            for c in (h..n).step_by(step) {
                let sum = a[at(r - h, c - h)] + a[at(r + h, c - h)] + a[at(r - h, c + h)] + a[at(r + h, c + h)];
                a[at(r, c)] = noise(sum);
            }
        }
        for r in (0..n).step_by(step) {
            for c in (h..n).step_by(step) {
                let sum = a[at(r + h, c)] + a[at(r + n - h, c)] + a[at(r, c - h)] + a[at(r, c + h)];
                a[at(r, c)] = noise(sum);
            }
        }
        for r in (h..n).step_by(step) {
            for c in (0..n).step_by(step) {
                let sum = a[at(r, c + h)] + a[at(r, c + n - h)] + a[at(r - h, c)] + a[at(r + h, c)];
                a[at(r, c)] = noise(sum);
            }
        }
        step /= 2;
        wibble /= decay;
    }
    let lo = a.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = a.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    a.iter().map(|v| (v - lo) / (hi - lo).max(f64::MIN_POSITIVE)).collect()
}

/// Image `key`'s fog map at `severity` for an image of `height` x `width`: the top-left crop of
/// the plasma over the next power of two of the larger side.
pub fn fog_map(key: u32, severity: u32, height: usize, width: usize) -> Vec<f32> {
    let decay = FOG[(severity.clamp(1, 5) - 1) as usize].1;
    let size = height.max(width).max(3).next_power_of_two();
    let mut i = 0u32;
    let map = plasma(size, decay, || {
        i += 1;
        rng::uniform(rng::rng_key(key, STREAM_FOG, i)) as f64
    });
    (0..height).flat_map(|r| map[r * size..r * size + width].iter().map(|&v| v as f32).collect::<Vec<_>>()).collect()
}

/// The fog maps of a batch (zeros for images without fog), as the GPU's fog buffer holds them.
pub fn fog_maps(specs: &[UnseenSpec], height: usize, width: usize) -> Vec<f32> {
    let mut out = vec![0.0; specs.len() * height * width];
    for (spec, map) in specs.iter().zip(out.chunks_exact_mut(height * width)) {
        if spec.corruption() == Some(Corruption::Fog) {
            map.copy_from_slice(&fog_map(spec.key, spec.severity, height, width));
        }
    }
    out
}

/// A named test case: `fog@3`.
pub fn case_name(corruption: Corruption, severity: u32) -> String {
    format!("{}@{severity}", corruption.name())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The spec's pixelate sizes and its NEAREST indices where the closed form differs.
    #[test]
    fn pixelate_geometry_matches_pillow() {
        let sizes: Vec<(usize, usize)> = (1..=5)
            .map(|s| match Params::new(Corruption::Pixelate, s, 66, 200).unwrap() {
                Params::Pixelate { col_taps, row_taps, .. } => (col_taps.len(), row_taps.len()),
                _ => unreachable!(),
            })
            .collect();
        assert_eq!(sizes, [(120, 39), (100, 33), (80, 26), (60, 19), (50, 16)]);
        // s3 columns: 80 -> 200, step 0.4; f64 accumulation gives index 2 at output 7 (the
        // closed form floor(7.5 * 0.4) = 3).
        let cols = nearest_indices(80, 200);
        for o in [7usize, 52, 57, 182] {
            let closed = ((o as f64 + 0.5) * 0.4).floor() as u32;
            assert_ne!(cols[o], closed, "s3 column {o}");
        }
        let rows = nearest_indices(16, 66);
        for o in [16usize, 49] {
            assert_ne!(rows[o], ((o as f64 + 0.5) * 16.0 / 66.0).floor() as u32, "s5 row {o}");
        }
        // BOX taps per axis at s1: 1 or 2 (x: 200 -> 120; y: 66 -> 39).
        let x = box_taps(200, 120);
        assert!(x.iter().all(|t| (1..=2).contains(&t.1)) && x.iter().any(|t| t.1 == 1));
        // A hand case: 6 -> 4, s = 1.5. Output 0 (centre 0.75) takes inputs 0, 1 (0.5, 1.5 in
        // (0, 1.5]); output 1 (centre 2.25) inputs 2 (2.5 in (1.5, 3]); output 2 takes 3, 4.
        assert_eq!(box_taps(6, 4).iter().map(|t| (t.0, t.1)).collect::<Vec<_>>(), [(0, 2), (2, 1), (3, 2), (5, 1)]);
        assert_eq!(box_taps(6, 4)[0].2, 1 << 21);
    }

    /// The spec's zoom blur geometry: the fixed row and column (t / (1 - (ch-1)/(n-1))) of a few
    /// factors and the divisors (count + 1).
    #[test]
    fn zoom_geometry_matches_the_spec() {
        assert_eq!(zoom_axis(66, 1.01), (66, 0, 67));
        assert_eq!(zoom_axis(200, 1.01), (199, 0, 201));
        let counts: Vec<usize> = (1..=5)
            .map(|s| match Params::new(Corruption::ZoomBlur, s, 66, 200).unwrap() {
                Params::ZoomBlur { zooms } => zooms.len() + 1,
                _ => unreachable!(),
            })
            .collect();
        assert_eq!(counts, [13, 17, 12, 14, 12]);
        let fixed = |n: usize, z: f64| {
            let (ch, t, m) = zoom_axis(n, z);
            t as f64 / (1.0 - (ch as f64 - 1.0) / (m as f64 - 1.0))
        };
        assert_eq!(fixed(66, 1.02), 0.0);
        assert!((fixed(200, 1.02) - 50.0).abs() < 1e-9);
        assert!((16.5..=32.5).contains(&fixed(66, 1.2)), "{}", fixed(66, 1.2));
        // The snow layers of the spec's table.
        let layers: Vec<(u32, u32, u32, u32, u32, u32)> = (1..=5)
            .map(|s| match Params::new(Corruption::Snow, s, 66, 200).unwrap() {
                Params::Snow { rows, cols, .. } => {
                    (rows.len, cols.len, rows.start, cols.start, rows.zoomed, cols.zoomed)
                }
                _ => unreachable!(),
            })
            .collect();
        assert_eq!(
            layers,
            [
                (22, 67, 22, 66, 66, 201),
                (33, 100, 16, 50, 66, 200),
                (17, 50, 24, 75, 68, 200),
                (15, 45, 25, 77, 68, 202),
                (27, 80, 19, 60, 68, 200)
            ]
        );
    }

    #[test]
    fn jpeg_tables_follow_ijg_scaling() {
        // Quality 25: scale 200, so 16 -> 32, 99 -> 198; quality 7: scale 714, clamped to 255.
        let t = quant_table(&LUMA_BASE, 25);
        assert_eq!((t[0], t[1]), (32, 22));
        assert_eq!(quant_table(&CHROMA_BASE, 25)[63], 198);
        assert_eq!(quant_table(&LUMA_BASE, 7)[0], 114);
        assert_eq!(quant_table(&LUMA_BASE, 7)[63], 255);
    }

    #[test]
    fn plasma_is_normalised_over_the_whole_map_and_falls_off_with_decay() {
        let mut k = 0;
        let mut u = || {
            k += 1;
            rng::uniform(rng::rng_key(9, 1, k)) as f64
        };
        let map = plasma(64, 2.0, &mut u);
        assert_eq!(map.len(), 64 * 64);
        assert_eq!(map.iter().cloned().fold(f64::INFINITY, f64::min), 0.0);
        assert_eq!(map.iter().cloned().fold(0.0, f64::max), 1.0);
        assert_eq!(k, 64 * 64 - 1, "one draw per point but the corner");
        // A crop need not span [0, 1].
        let crop = fog_map(3, 1, 10, 20);
        assert_eq!(crop.len(), 200);
        assert!(crop.iter().all(|v| (0.0..=1.0).contains(v)));
    }

    #[test]
    fn every_corruption_has_a_name_and_a_kind() {
        for c in Corruption::ALL {
            assert_eq!(Corruption::by_name(c.name()), Some(c));
            assert_eq!(Corruption::of_kind(c.kind()), Some(c));
        }
        assert_eq!(Corruption::of_kind(0), None);
        assert!(check_severity(0).is_err() && check_severity(6).is_err() && check_severity(5).is_ok());
    }
}
