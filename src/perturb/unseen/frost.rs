//! Frost textures: the project's own (ice crystals grown by [`generate`], committed in
//! `assets/frost/` and embedded in the binary), or ImageNet-C's `frost1.png .. frost5.jpg` from a
//! folder the user names. Either way each is enlarged by 1.1 with OpenCV's bicubic filter, as
//! the package does, and frost crops one image-sized window of one of the five at random.

use std::path::Path;

use crate::error::{Error, Result};
use crate::perturb::rng;

/// The five textures' sizes (rows, cols): ImageNet-C's, so crops are drawn from the same ranges.
pub const SIZES: [(u32, u32); 5] = [(600, 900), (315, 560), (315, 560), (350, 527), (495, 660)];

/// How each of our textures looks: background colour, crystals per 10 000 px, and a seed.
const STYLES: [([f32; 3], f32, u32); 5] = [
    ([72.0, 142.0, 160.0], 14.0, 1),
    ([198.0, 200.0, 210.0], 30.0, 2),
    ([196.0, 198.0, 208.0], 28.0, 3),
    ([130.0, 145.0, 157.0], 16.0, 4),
    ([108.0, 118.0, 130.0], 14.0, 5),
];
const ICE: [f32; 3] = [226.0, 238.0, 250.0];

/// The file names of texture i (0-based) in `assets/frost/` and in an ImageNet-C folder.
pub fn file_name(i: usize) -> String {
    format!("frost{}.png", i + 1)
}

/// Texels of the five enlarged textures, one u32 each (R | G << 8 | B << 16), row-major, one
/// after another.
#[derive(Clone, Debug, Default)]
pub struct Textures {
    pub texels: Vec<u32>,
    /// (first texel, rows, cols) per texture.
    layout: Vec<(u32, u32, u32)>,
}

impl Textures {
    /// No textures (for runs without frost).
    pub fn empty() -> Textures {
        Textures::default()
    }

    /// Textures as given, each enlarged to ceil(1.1 size) as the package does.
    pub fn from_images(images: &[image::RgbImage]) -> Textures {
        let mut t = Textures::default();
        for img in images {
            let cols = (img.width() as f64 * 1.1).ceil() as u32;
            let rows = (img.height() as f64 * 1.1).ceil() as u32;
            t.layout.push((t.texels.len() as u32, rows, cols));
            t.texels.extend(resize_cubic(img, cols, rows));
        }
        t
    }

    /// The project's textures, embedded at build time from `assets/frost/`.
    pub fn builtin() -> Result<Textures> {
        let files: [&[u8]; 5] = [
            include_bytes!("../../../assets/frost/frost1.png"),
            include_bytes!("../../../assets/frost/frost2.png"),
            include_bytes!("../../../assets/frost/frost3.png"),
            include_bytes!("../../../assets/frost/frost4.png"),
            include_bytes!("../../../assets/frost/frost5.png"),
        ];
        let images = files
            .iter()
            .enumerate()
            .map(|(i, bytes)| {
                let img = image::load_from_memory(bytes)
                    .map_err(|e| Error::invalid(format!("built-in texture {}: {e}", file_name(i))))?;
                Ok(img.to_rgb8())
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Textures::from_images(&images))
    }

    /// ImageNet-C's textures from `dir`: `frostN.png` or `frostN.jpg` for N = 1..5 (alpha dropped).
    pub fn from_dir(dir: &Path) -> Result<Textures> {
        let images = (1..=5)
            .map(|n| {
                let path = ["png", "jpg"]
                    .iter()
                    .map(|ext| dir.join(format!("frost{n}.{ext}")))
                    .find(|p| p.is_file())
                    .ok_or_else(|| {
                    Error::setting(
                        "--frost-textures",
                        format!("--frost-textures {}: no frost{n}.png or frost{n}.jpg there", dir.display()),
                    )
                })?;
                let img = image::open(&path).map_err(|e| Error::bad_file(&path, e))?;
                Ok(img.to_rgb8())
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Textures::from_images(&images))
    }

    /// The textures `--frost-textures` names, or the project's own.
    pub fn load(dir: Option<&Path>) -> Result<Textures> {
        dir.map_or_else(Textures::builtin, Textures::from_dir)
    }

    /// Refuse textures smaller than the image (no window to crop).
    pub fn check(&self, height: usize, width: usize) -> Result<()> {
        for (i, &(_, rows, cols)) in self.layout.iter().enumerate() {
            if (rows as usize) < height || (cols as usize) < width {
                return Err(Error::invalid(format!(
                    "frost texture {} is {rows}x{cols} after enlarging, smaller than the {height}x{width} images",
                    i + 1
                )));
            }
        }
        Ok(())
    }

    /// A random crop of `height` x `width`: texture uniform over the five, then top row and left
    /// column (`draw(i)` is the i-th draw). Returns (first texel, row stride).
    pub fn crop(&self, height: usize, width: usize, draw: impl Fn(u32) -> u32) -> (u32, u32) {
        if self.layout.is_empty() {
            return (0, 0);
        }
        let (first, rows, cols) = self.layout[draw(0) as usize % self.layout.len()];
        let r0 = draw(1) % (rows.saturating_sub(height as u32)).max(1);
        let c0 = draw(2) % (cols.saturating_sub(width as u32)).max(1);
        (first + r0 * cols + c0, cols)
    }
}

/// OpenCV's INTER_CUBIC resize of 8-bit images (a = -0.75, edges replicated, 11-bit weights,
/// rounding from 22 bits), packed one texel to a u32.
pub fn resize_cubic(img: &image::RgbImage, cols: u32, rows: u32) -> Vec<u32> {
    const A: f32 = -0.75;
    let weights = |f: f32| -> [i32; 4] {
        let w0 = ((A * (f + 1.0) - 5.0 * A) * (f + 1.0) + 8.0 * A) * (f + 1.0) - 4.0 * A;
        let w1 = ((A + 2.0) * f - (A + 3.0)) * f * f + 1.0;
        let w2 = ((A + 2.0) * (1.0 - f) - (A + 3.0)) * (1.0 - f) * (1.0 - f) + 1.0;
        let w3 = 1.0 - w0 - w1 - w2;
        [w0, w1, w2, w3].map(|w| (w * 2048.0).round() as i32)
    };
    let taps = |n_in: u32, n_out: u32| -> Vec<([usize; 4], [i32; 4])> {
        let scale = (n_in as f64 / n_out as f64) as f32;
        (0..n_out)
            .map(|o| {
                let f = (o as f32 + 0.5) * scale - 0.5;
                let s = f.floor();
                let idx = std::array::from_fn(|k| (s as i64 - 1 + k as i64).clamp(0, n_in as i64 - 1) as usize);
                (idx, weights(f - s))
            })
            .collect()
    };
    let (w, h) = img.dimensions();
    let (xt, yt) = (taps(w, cols), taps(h, rows));
    let src = img.as_raw();
    // Horizontal pass kept at full precision (values x 2048), then vertical with rounding.
    let mut wide = vec![0i32; h as usize * cols as usize * 3];
    for y in 0..h as usize {
        for (x, (idx, wt)) in xt.iter().enumerate() {
            for c in 0..3 {
                wide[(y * cols as usize + x) * 3 + c] =
                    (0..4).map(|k| src[(y * w as usize + idx[k]) * 3 + c] as i32 * wt[k]).sum();
            }
        }
    }
    let mut out = Vec::with_capacity(rows as usize * cols as usize);
    for (idx, wt) in &yt {
        for x in 0..cols as usize {
            let mut texel = 0u32;
            for c in 0..3 {
                let v: i64 = (0..4).map(|k| wide[(idx[k] * cols as usize + x) * 3 + c] as i64 * wt[k] as i64).sum();
                texel |= (((v + (1 << 21)) >> 22).clamp(0, 255) as u32) << (8 * c);
            }
            out.push(texel);
        }
    }
    out
}

/// Our frost texture i (0-based): a smooth, mottled background under ice crystals, each a
/// needle with side branches at 60 degrees that branch again, grown from random seeds. Every
/// draw comes from the counter RNG, so the textures are the same on every machine.
pub fn generate(i: usize) -> image::RgbImage {
    let (rows, cols) = SIZES[i];
    let (background, density, seed) = STYLES[i];
    let (h, w) = (rows as usize, cols as usize);
    let mut n = 0u32;
    let mut uniform = move || {
        n += 1;
        rng::uniform(rng::rng_key(seed, 0x6963_6521, n))
    };
    // Mottling: value noise on a 48 px lattice with smoothstep, two octaves.
    let mottle = {
        let lattice = |cell: usize, uniform: &mut dyn FnMut() -> f32| {
            let (lr, lc) = (h / cell + 2, w / cell + 2);
            let v: Vec<f32> = (0..lr * lc).map(|_| uniform()).collect();
            move |y: usize, x: usize| {
                let (fy, fx) = (y as f32 / cell as f32, x as f32 / cell as f32);
                let (y0, x0) = (fy as usize, fx as usize);
                let s = |t: f32| t * t * (3.0 - 2.0 * t);
                let (ty, tx) = (s(fy - y0 as f32), s(fx - x0 as f32));
                let at = |r: usize, c: usize| v[r * lc + c];
                let top = at(y0, x0) * (1.0 - tx) + at(y0, x0 + 1) * tx;
                let bottom = at(y0 + 1, x0) * (1.0 - tx) + at(y0 + 1, x0 + 1) * tx;
                top * (1.0 - ty) + bottom * ty
            }
        };
        let coarse = lattice(96, &mut uniform);
        let fine = lattice(32, &mut uniform);
        move |y: usize, x: usize| 0.7 * coarse(y, x) + 0.3 * fine(y, x)
    };
    let mut ice = vec![0.0f32; h * w];
    let crystals = (density * (h * w) as f32 / 10_000.0) as usize;
    let mut stack = Vec::new();
    for _ in 0..crystals {
        let (y, x) = (uniform() * h as f32, uniform() * w as f32);
        let angle = uniform() * std::f32::consts::TAU;
        let length = 8.0 + 45.0 * uniform() * uniform();
        stack.push((y, x, angle, length, 2u32, 0.5 + 0.5 * uniform()));
    }
    while let Some((mut y, mut x, mut angle, length, depth, strength)) = stack.pop() {
        let mut travelled = 0.0;
        let mut next_branch = 3.0 + 5.0 * uniform();
        while travelled < length {
            splat(&mut ice, h, w, y, x, strength * 0.45);
            angle += 0.08 * (uniform() - 0.5);
            y += 0.7 * angle.sin();
            x += 0.7 * angle.cos();
            travelled += 0.7;
            if depth > 0 && travelled >= next_branch {
                next_branch += 3.0 + 6.0 * uniform();
                let rest = (length - travelled) * 0.5;
                for side in [-1.0f32, 1.0] {
                    if uniform() < 0.8 && rest > 2.0 {
                        stack.push((y, x, angle + side * std::f32::consts::FRAC_PI_3, rest, depth - 1, strength * 0.8));
                    }
                }
            }
        }
    }
    // Soften by a 3x3 box, then saturate: dense ice turns white, single needles stay faint.
    let soft: Vec<f32> = (0..h * w)
        .map(|p| {
            let (y, x) = (p / w, p % w);
            let mut s = 0.0;
            for dy in [-1i64, 0, 1] {
                for dx in [-1i64, 0, 1] {
                    let r = (y as i64 + dy).clamp(0, h as i64 - 1) as usize;
                    let c = (x as i64 + dx).clamp(0, w as i64 - 1) as usize;
                    s += ice[r * w + c];
                }
            }
            1.0 - (-0.9 * (0.4 * ice[p] + 0.6 * s / 9.0)).exp()
        })
        .collect();
    image::RgbImage::from_fn(cols, rows, |x, y| {
        let (x, y) = (x as usize, y as usize);
        let m = 0.6 + 0.8 * mottle(y, x);
        let a = soft[y * w + x];
        image::Rgb(std::array::from_fn(|c| ((background[c] * m).min(255.0) * (1.0 - a) + ICE[c] * a).round() as u8))
    })
}

/// Add `amount` at (y, x), bilinearly over the four nearest pixels.
fn splat(map: &mut [f32], h: usize, w: usize, y: f32, x: f32, amount: f32) {
    let (y0, x0) = (y.floor(), x.floor());
    let (fy, fx) = (y - y0, x - x0);
    for (dy, wy) in [(0, 1.0 - fy), (1, fy)] {
        for (dx, wx) in [(0, 1.0 - fx), (1, fx)] {
            let (r, c) = (y0 as i64 + dy, x0 as i64 + dx);
            if r >= 0 && c >= 0 && (r as usize) < h && (c as usize) < w {
                map[r as usize * w + c as usize] += amount * wy * wx;
            }
        }
    }
}

/// Write our five textures into `dir` (what `autojoin assets frost` does).
pub fn write_all(dir: &Path) -> Result<Vec<std::path::PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::invalid(format!("{}: {e}", dir.display())))?;
    (0..SIZES.len())
        .map(|i| {
            let path = dir.join(file_name(i));
            let mut png = Vec::new();
            generate(i)
                .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                .map_err(|e| Error::bad_file(&path, e))?;
            crate::fsutil::write_atomic(&path, &png)?;
            Ok(path)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The committed textures are what the generator makes (regenerating them changes nothing).
    #[test]
    fn committed_textures_are_the_generators() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/frost");
        for i in 0..SIZES.len() {
            let path = root.join(file_name(i));
            let committed = image::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).to_rgb8();
            let made = generate(i);
            assert_eq!(committed.dimensions(), made.dimensions(), "{}", path.display());
            let off = committed.as_raw().iter().zip(made.as_raw()).filter(|(a, b)| a.abs_diff(**b) > 1).count();
            assert_eq!(off, 0, "{}: {off} values differ by more than 1 from the generator's", path.display());
        }
    }

    /// Hand case of OpenCV's bicubic: enlarging a flat image keeps it flat, and the enlarged
    /// size is ceil(1.1 size) (900 x 1.1 = 990.0000000000001 gives 991).
    #[test]
    fn enlarging_follows_opencv() {
        let flat = image::RgbImage::from_pixel(900, 20, image::Rgb([10, 128, 250]));
        let t = Textures::from_images(&[flat]);
        assert_eq!(t.layout, [(0, 22, 991)]);
        assert!(t.texels.iter().all(|&v| v == 10 | 128 << 8 | 250 << 16));
        // A step edge overshoots on both sides (a = -0.75) and stays within 8 bits.
        let step = image::RgbImage::from_fn(8, 1, |x, _| image::Rgb([if x < 4 { 0 } else { 255 }; 3]));
        let r: Vec<u32> = resize_cubic(&step, 16, 1).iter().map(|t| t & 255).collect();
        assert_eq!((r[0], r[15]), (0, 255));
        assert!(r.windows(2).filter(|p| p[0] > p[1]).count() <= 2, "{r:?}");
        let crop = t.crop(10, 100, |i| [0, 5, 7][i as usize]);
        assert_eq!(crop, (5 * 991 + 7, 991));
    }
}
