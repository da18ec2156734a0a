//! The frame every image becomes before it reaches a model: RGB, 66 rows by 200 columns
//! (docs/method.md). Data sets store it as HWC u8; networks take it as CHW f32 in [0, 1].

pub const WIDTH: usize = 200;
pub const HEIGHT: usize = 66;
pub const CHANNELS: usize = 3;
/// Values in one frame (bytes as u8, elements as f32).
pub const LEN: usize = CHANNELS * HEIGHT * WIDTH;
/// The per-sample shape of a network input, `[channels, height, width]`.
pub const SHAPE: [usize; 3] = [CHANNELS, HEIGHT, WIDTH];

/// A frame file as the network sees it: decoded and area-resized to 200 x 66, HWC RGB u8.
pub fn load(path: &std::path::Path) -> crate::Result<Vec<u8>> {
    let (w, h, rgb) = crate::plot::load_rgb(path)?;
    if (w, h) == (WIDTH, HEIGHT) {
        return Ok(rgb);
    }
    let img = image::RgbImage::from_raw(w as u32, h as u32, rgb).expect("decoded sizes match");
    // thumbnail() averages the source pixels each target pixel covers: an area filter.
    Ok(image::imageops::thumbnail(&img, WIDTH as u32, HEIGHT as u32).into_raw())
}

/// HWC u8 frames to the network input: CHW f32 in [0, 1] (as the perturbation pass writes it).
pub fn to_network(hwc: &[u8]) -> Vec<f32> {
    let mut out = Vec::with_capacity(hwc.len());
    for frame in hwc.chunks(LEN) {
        for c in 0..CHANNELS {
            out.extend(frame.chunks_exact(CHANNELS).map(|p| p[c] as f32 / 255.0));
        }
    }
    out
}

/// A network input back to HWC u8 frames (rounded to nearest).
pub fn from_network(chw: &[f32]) -> Vec<u8> {
    let pixels = HEIGHT * WIDTH;
    let mut out = vec![0u8; chw.len()];
    for (frame, dst) in chw.chunks(LEN).zip(out.chunks_mut(LEN)) {
        for (i, px) in dst.chunks_exact_mut(CHANNELS).enumerate() {
            for (c, v) in px.iter_mut().enumerate() {
                *v = (frame[c * pixels + i] * 255.0).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}
