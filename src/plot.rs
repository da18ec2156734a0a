//! Pictures: an RGB canvas with rectangles, blits and a built-in 5x7 pixel font, saved as PNG.
//! Enough for labelled grids and bar charts without a font file.

use std::path::Path;

use crate::error::{Error, Result};

pub type Rgb = [u8; 3];
pub const WHITE: Rgb = [255, 255, 255];
pub const BLACK: Rgb = [0, 0, 0];
/// Colours of the series of a chart, in order.
pub const PALETTE: [Rgb; 8] = [
    [90, 90, 90],
    [70, 110, 180],
    [200, 90, 60],
    [80, 160, 90],
    [150, 90, 170],
    [220, 170, 40],
    [60, 170, 180],
    [170, 60, 100],
];
const GRID: Rgb = [220, 220, 220];

/// Rows of a 5-pixel-wide glyph, most significant of the low 5 bits on the left.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_lowercase() {
        '0' => [0b01110, 0b10001, 0b10011, 0b10101, 0b11001, 0b10001, 0b01110],
        '1' => [0b00100, 0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110],
        '2' => [0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b01000, 0b11111],
        '3' => [0b11111, 0b00010, 0b00100, 0b00010, 0b00001, 0b10001, 0b01110],
        '4' => [0b00010, 0b00110, 0b01010, 0b10010, 0b11111, 0b00010, 0b00010],
        '5' => [0b11111, 0b10000, 0b11110, 0b00001, 0b00001, 0b10001, 0b01110],
        '6' => [0b00110, 0b01000, 0b10000, 0b11110, 0b10001, 0b10001, 0b01110],
        '7' => [0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b01000, 0b01000],
        '8' => [0b01110, 0b10001, 0b10001, 0b01110, 0b10001, 0b10001, 0b01110],
        '9' => [0b01110, 0b10001, 0b10001, 0b01111, 0b00001, 0b00010, 0b01100],
        'a' => [0b00000, 0b00000, 0b01110, 0b00001, 0b01111, 0b10001, 0b01111],
        'b' => [0b10000, 0b10000, 0b10110, 0b11001, 0b10001, 0b10001, 0b11110],
        'c' => [0b00000, 0b00000, 0b01110, 0b10000, 0b10000, 0b10001, 0b01110],
        'd' => [0b00001, 0b00001, 0b01101, 0b10011, 0b10001, 0b10001, 0b01111],
        'e' => [0b00000, 0b00000, 0b01110, 0b10001, 0b11111, 0b10000, 0b01110],
        'f' => [0b00110, 0b01001, 0b01000, 0b11100, 0b01000, 0b01000, 0b01000],
        'g' => [0b00000, 0b01111, 0b10001, 0b10001, 0b01111, 0b00001, 0b01110],
        'h' => [0b10000, 0b10000, 0b10110, 0b11001, 0b10001, 0b10001, 0b10001],
        'i' => [0b00100, 0b00000, 0b01100, 0b00100, 0b00100, 0b00100, 0b01110],
        'j' => [0b00010, 0b00000, 0b00110, 0b00010, 0b00010, 0b10010, 0b01100],
        'k' => [0b10000, 0b10000, 0b10010, 0b10100, 0b11000, 0b10100, 0b10010],
        'l' => [0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110],
        'm' => [0b00000, 0b00000, 0b11010, 0b10101, 0b10101, 0b10001, 0b10001],
        'n' => [0b00000, 0b00000, 0b10110, 0b11001, 0b10001, 0b10001, 0b10001],
        'o' => [0b00000, 0b00000, 0b01110, 0b10001, 0b10001, 0b10001, 0b01110],
        'p' => [0b00000, 0b00000, 0b11110, 0b10001, 0b11110, 0b10000, 0b10000],
        'q' => [0b00000, 0b00000, 0b01101, 0b10011, 0b01111, 0b00001, 0b00001],
        'r' => [0b00000, 0b00000, 0b10110, 0b11001, 0b10000, 0b10000, 0b10000],
        's' => [0b00000, 0b00000, 0b01110, 0b10000, 0b01110, 0b00001, 0b11110],
        't' => [0b01000, 0b01000, 0b11100, 0b01000, 0b01000, 0b01001, 0b00110],
        'u' => [0b00000, 0b00000, 0b10001, 0b10001, 0b10001, 0b10011, 0b01101],
        'v' => [0b00000, 0b00000, 0b10001, 0b10001, 0b10001, 0b01010, 0b00100],
        'w' => [0b00000, 0b00000, 0b10001, 0b10001, 0b10101, 0b10101, 0b01010],
        'x' => [0b00000, 0b00000, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001],
        'y' => [0b00000, 0b00000, 0b10001, 0b10001, 0b01111, 0b00001, 0b01110],
        'z' => [0b00000, 0b00000, 0b11111, 0b00010, 0b00100, 0b01000, 0b11111],
        '_' => [0, 0, 0, 0, 0, 0, 0b11111],
        '.' => [0, 0, 0, 0, 0, 0b01100, 0b01100],
        ',' => [0, 0, 0, 0, 0b01100, 0b00100, 0b01000],
        '-' => [0, 0, 0, 0b11111, 0, 0, 0],
        '+' => [0, 0b00100, 0b00100, 0b11111, 0b00100, 0b00100, 0],
        '=' => [0, 0, 0b11111, 0, 0b11111, 0, 0],
        ':' => [0, 0b01100, 0b01100, 0, 0b01100, 0b01100, 0],
        '%' => [0b11000, 0b11001, 0b00010, 0b00100, 0b01000, 0b10011, 0b00011],
        '/' => [0, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0],
        '(' => [0b00010, 0b00100, 0b01000, 0b01000, 0b01000, 0b00100, 0b00010],
        ')' => [0b01000, 0b00100, 0b00010, 0b00010, 0b00010, 0b00100, 0b01000],
        '@' => [0b01110, 0b10001, 0b10111, 0b10101, 0b10111, 0b10000, 0b01110],
        ' ' => [0; 7],
        _ => [0b11111, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b11111],
    }
}

/// Pixels a character advances at scale 1.
pub const CHAR_WIDTH: usize = 6;
pub const CHAR_HEIGHT: usize = 7;

pub struct Canvas {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
}

impl Canvas {
    pub fn new(width: usize, height: usize, background: Rgb) -> Canvas {
        Canvas { width, height, pixels: background.repeat(width * height) }
    }

    pub fn set(&mut self, x: usize, y: usize, c: Rgb) {
        if x < self.width && y < self.height {
            let i = 3 * (y * self.width + x);
            self.pixels[i..i + 3].copy_from_slice(&c);
        }
    }

    pub fn fill_rect(&mut self, x: usize, y: usize, w: usize, h: usize, c: Rgb) {
        for yy in y..(y + h).min(self.height) {
            for xx in x..(x + w).min(self.width) {
                self.set(xx, yy, c);
            }
        }
    }

    /// Copy an HWC RGB image with its top-left corner at (x, y).
    pub fn blit(&mut self, x: usize, y: usize, w: usize, h: usize, rgb: &[u8]) {
        for yy in 0..h {
            for xx in 0..w {
                let i = 3 * (yy * w + xx);
                self.set(x + xx, y + yy, [rgb[i], rgb[i + 1], rgb[i + 2]]);
            }
        }
    }

    /// Draw `text` with its top-left corner at (x, y), each font pixel `scale` pixels wide.
    pub fn text(&mut self, x: usize, y: usize, text: &str, c: Rgb, scale: usize) {
        for (n, ch) in text.chars().enumerate() {
            for (row, bits) in glyph(ch).iter().enumerate() {
                for col in 0..5 {
                    if bits >> (4 - col) & 1 == 1 {
                        self.fill_rect(x + (n * CHAR_WIDTH + col) * scale, y + row * scale, scale, scale, c);
                    }
                }
            }
        }
    }

    /// A line from (x0, y0) to (x1, y1), two pixels thick (Bresenham).
    pub fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: Rgb) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            if x >= 0 && y >= 0 {
                self.fill_rect(x as usize, y as usize, 2, 2, c);
            }
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// Save as the extension says (see [`save_rgb`]).
    pub fn save(&self, path: &Path) -> Result<()> {
        save_rgb(path, self.width, self.height, &self.pixels)
    }

    /// The image file's bytes, in the format `path`'s extension names.
    pub fn encode(&self, path: &Path) -> Result<Vec<u8>> {
        encode(path, self.width, self.height, &self.pixels)
    }
}

/// JPEG quality of saved images.
const JPEG_QUALITY: u8 = 90;

/// The image format a path's extension names: PNG or JPEG; anything else is refused before
/// any work is done.
pub fn image_format(path: &Path) -> Result<image::ImageFormat> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("png") => Ok(image::ImageFormat::Png),
        Some("jpg" | "jpeg") => Ok(image::ImageFormat::Jpeg),
        _ => Err(Error::invalid(format!("{}: write .png or .jpg/.jpeg images", path.display()))),
    }
}

/// Encode an HWC RGB image in the format its extension names and write it atomically.
pub fn save_rgb(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<()> {
    crate::fsutil::write_atomic(path, &encode(path, width, height, rgb)?)
}

/// An HWC RGB image encoded in the format `path`'s extension names.
pub fn encode(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<Vec<u8>> {
    let mut data = Vec::new();
    let (w, h, colour) = (width as u32, height as u32, image::ExtendedColorType::Rgb8);
    let encoded = match image_format(path)? {
        image::ImageFormat::Jpeg => {
            let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut data, JPEG_QUALITY);
            image::ImageEncoder::write_image(encoder, rgb, w, h, colour)
        }
        _ => image::ImageEncoder::write_image(image::codecs::png::PngEncoder::new(&mut data), rgb, w, h, colour),
    };
    encoded.map_err(|e| Error::bad_file(path, format!("cannot encode the image: {e}")))?;
    Ok(data)
}

/// Read any image file `image` decodes as HWC RGB u8: (width, height, pixels).
pub fn load_rgb(path: &Path) -> Result<(usize, usize, Vec<u8>)> {
    let img = image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?
        .decode()
        .map_err(|e| Error::bad_file(path, format!("cannot decode image: {e}")))?
        .to_rgb8();
    Ok((img.width() as usize, img.height() as usize, img.into_raw()))
}

/// One line of a [`line_chart`]: a value per x (0, 1, ...); non-finite values are gaps.
pub struct Series {
    pub name: String,
    pub values: Vec<f64>,
}

/// A line chart of `series` over x = 0, 1, ... (`x_label` under the axis), y linear or (`log`)
/// log10, with grid lines at nice values and a legend.
pub fn line_chart(title: &str, x_label: &str, series: &[Series], log: bool) -> Canvas {
    let (left, top, plot_w, plot_h) = (56, 36, 420, 200);
    let legend_w = 16 + series.iter().map(|s| s.name.len()).max().unwrap_or(0) * CHAR_WIDTH;
    let mut canvas = Canvas::new(left + plot_w + legend_w + 24, top + plot_h + 36, WHITE);
    canvas.text(8, 8, title, BLACK, 2);
    let scale = |v: f64| if log { v.log10() } else { v };
    let shown: Vec<f64> = series
        .iter()
        .flat_map(|s| &s.values)
        .copied()
        .filter(|v| v.is_finite() && (!log || *v > 0.0))
        .map(scale)
        .collect();
    let points = series.iter().map(|s| s.values.len()).max().unwrap_or(0);
    let (mut lo, mut hi) = shown.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        (lo, hi) = (lo - 0.5, hi + 0.5);
    }
    let y_of = |v: f64| top as f64 + plot_h as f64 * (1.0 - (scale(v) - lo) / (hi - lo));
    let x_of = |i: usize| left as f64 + plot_w as f64 * i as f64 / (points.max(2) - 1) as f64;
    // Five grid lines, labelled with the value they stand for.
    for k in 0..5 {
        let at = lo + (hi - lo) * k as f64 / 4.0;
        let value = if log { 10f64.powf(at) } else { at };
        let y = (top as f64 + plot_h as f64 * (1.0 - k as f64 / 4.0)).round() as usize;
        canvas.fill_rect(left, y, plot_w, 1, GRID);
        let label = if value.abs() >= 100.0 { format!("{value:.0}") } else { format!("{value:.3}") };
        canvas.text(4, y.saturating_sub(CHAR_HEIGHT / 2), &label[..label.len().min(8)], BLACK, 1);
    }
    canvas.text(left + plot_w / 2, top + plot_h + 20, x_label, BLACK, 1);
    canvas.text(left, top + plot_h + 8, "0", BLACK, 1);
    let last = points.saturating_sub(1).to_string();
    canvas.text(left + plot_w - last.len() * CHAR_WIDTH, top + plot_h + 8, &last, BLACK, 1);
    for (n, s) in series.iter().enumerate() {
        let colour = PALETTE[n % PALETTE.len()];
        let drawable = |v: f64| v.is_finite() && (!log || v > 0.0);
        for i in 1..s.values.len() {
            let (a, b) = (s.values[i - 1], s.values[i]);
            if drawable(a) && drawable(b) {
                let p = |i: usize, v: f64| (x_of(i).round() as i64, y_of(v).round() as i64);
                canvas.line(p(i - 1, a), p(i, b), colour);
            }
        }
        if s.values.len() == 1 && drawable(s.values[0]) {
            canvas.fill_rect(x_of(0) as usize, y_of(s.values[0]) as usize, 4, 4, colour);
        }
        let y = top + n * 14;
        canvas.fill_rect(left + plot_w + 12, y, 10, 10, colour);
        canvas.text(left + plot_w + 26, y + 2, &s.name, BLACK, 1);
    }
    canvas
}
