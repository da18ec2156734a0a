//! The frame every image becomes before it reaches a model: RGB, 66 rows by 200 columns
//! (docs/method.md). Data sets store it as HWC u8; networks take it as CHW f32 in [0, 1].

pub const WIDTH: usize = 200;
pub const HEIGHT: usize = 66;
pub const CHANNELS: usize = 3;
/// Values in one frame (bytes as u8, elements as f32).
pub const LEN: usize = CHANNELS * HEIGHT * WIDTH;
/// The per-sample shape of a network input, `[channels, height, width]`.
pub const SHAPE: [usize; 3] = [CHANNELS, HEIGHT, WIDTH];

/// Pixels cut from each edge of a recorded frame before it is resized (`--crop TOP,BOTTOM` or
/// `TOP,BOTTOM,LEFT,RIGHT`): the sky above the road, the car's hood below it. Written in
/// `config.json` as that text, so a run's model is always fed frames cut the same way.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Crop {
    pub top: usize,
    pub bottom: usize,
    pub left: usize,
    pub right: usize,
}

impl Crop {
    /// `TOP,BOTTOM` or `TOP,BOTTOM,LEFT,RIGHT`, in pixels of the recorded frame.
    pub fn parse(text: &str) -> std::result::Result<Crop, String> {
        let parts: std::result::Result<Vec<usize>, _> = text.split(',').map(|p| p.trim().parse::<usize>()).collect();
        match parts.as_deref() {
            Ok(&[top, bottom]) => Ok(Crop { top, bottom, left: 0, right: 0 }),
            Ok(&[top, bottom, left, right]) => Ok(Crop { top, bottom, left, right }),
            _ => Err(format!("{text:?}: expected TOP,BOTTOM or TOP,BOTTOM,LEFT,RIGHT in whole pixels")),
        }
    }

    /// The rectangle a `width` x `height` frame keeps: (x, y, width, height), or what is wrong.
    pub fn kept(&self, width: usize, height: usize) -> std::result::Result<(usize, usize, usize, usize), String> {
        let (w, h) = (width.checked_sub(self.left + self.right), height.checked_sub(self.top + self.bottom));
        match (w, h) {
            (Some(w), Some(h)) if w > 0 && h > 0 => Ok((self.left, self.top, w, h)),
            _ => Err(format!("--crop {self} leaves no pixels of a {width} x {height} frame")),
        }
    }
}

impl std::fmt::Display for Crop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Crop { top, bottom, left, right } = self;
        if (left, right) == (&0, &0) { write!(f, "{top},{bottom}") } else { write!(f, "{top},{bottom},{left},{right}") }
    }
}

impl serde::Serialize for Crop {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for Crop {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Crop, D::Error> {
        Crop::parse(&String::deserialize(d)?).map_err(serde::de::Error::custom)
    }
}

/// A frame file as the network sees it: decoded, cut by `crop`, and area-resized to 200 x 66,
/// HWC RGB u8.
pub fn load(path: &std::path::Path, crop: Option<Crop>) -> crate::Result<Vec<u8>> {
    let (w, h, rgb) = crate::plot::load_rgb(path)?;
    fit(w, h, rgb, crop).map_err(|what| crate::Error::bad_file(path, what))
}

/// A decoded `width` x `height` HWC RGB frame cut by `crop` and area-resized to 200 x 66.
pub fn fit(width: usize, height: usize, rgb: Vec<u8>, crop: Option<Crop>) -> std::result::Result<Vec<u8>, String> {
    let mut img = image::RgbImage::from_raw(width as u32, height as u32, rgb).expect("decoded sizes match");
    if let Some(crop) = crop {
        let (x, y, w, h) = crop.kept(width, height)?;
        img = image::imageops::crop_imm(&img, x as u32, y as u32, w as u32, h as u32).to_image();
    }
    if (img.width() as usize, img.height() as usize) == (WIDTH, HEIGHT) {
        return Ok(img.into_raw());
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame whose every byte tells where it came from: (x, y, channel) -> x + 7y + 3c mod 251.
    fn numbered(width: usize, height: usize) -> Vec<u8> {
        let mut rgb = Vec::with_capacity(width * height * CHANNELS);
        for y in 0..height {
            for x in 0..width {
                rgb.extend((0..CHANNELS).map(|c| ((x + 7 * y + 3 * c) % 251) as u8));
            }
        }
        rgb
    }

    #[test]
    fn a_crop_to_the_frame_size_keeps_exactly_its_pixels() {
        // 210 x 80, cut 4 above, 10 below, 3 left, 7 right: 200 x 66 left, so nothing is resized.
        let crop = Crop { top: 4, bottom: 10, left: 3, right: 7 };
        let out = fit(210, 80, numbered(210, 80), Some(crop)).unwrap();
        let source = numbered(210, 80);
        for (y, x, c) in [(0, 0, 0), (0, 199, 2), (65, 0, 1), (65, 199, 0), (30, 101, 2)] {
            let want = source[((y + 4) * 210 + x + 3) * CHANNELS + c];
            assert_eq!(out[(y * WIDTH + x) * CHANNELS + c], want, "pixel ({x}, {y}) channel {c}");
        }
        assert_eq!(out.len(), LEN);
    }

    #[test]
    fn only_the_kept_rectangle_reaches_the_resize() {
        // The kept rectangle one grey, everything cut another: the resized frame is all the first.
        let (w, h) = (320, 160);
        let crop = Crop { top: 60, bottom: 25, left: 0, right: 0 };
        let mut rgb = vec![200u8; w * h * CHANNELS];
        rgb[(60 * w) * CHANNELS..((h - 25) * w) * CHANNELS].fill(17);
        let out = fit(w, h, rgb.clone(), Some(crop)).unwrap();
        assert!(out.iter().all(|&v| v == 17), "a cut pixel leaked into the frame");
        // Uncropped, the same frame mixes both.
        let whole = fit(w, h, rgb, None).unwrap();
        assert!(whole.contains(&200) && whole.contains(&17));
    }

    #[test]
    fn crops_parse_print_and_refuse() {
        assert_eq!(Crop::parse("60,25").unwrap(), Crop { top: 60, bottom: 25, left: 0, right: 0 });
        let c = Crop::parse("1, 2,3,4").unwrap();
        assert_eq!(c, Crop { top: 1, bottom: 2, left: 3, right: 4 });
        assert_eq!(c.to_string(), "1,2,3,4");
        assert_eq!(Crop::parse("60,25").unwrap().to_string(), "60,25");
        for bad in ["60", "1,2,3", "a,b", "-1,2", "1,2,3,4,5"] {
            assert!(Crop::parse(bad).is_err(), "{bad} parsed");
        }
        let json = serde_json::to_string(&c).unwrap();
        assert_eq!(json, "\"1,2,3,4\"");
        assert_eq!(serde_json::from_str::<Crop>(&json).unwrap(), c);
        let err = fit(10, 10, vec![0; 300], Some(Crop { top: 5, bottom: 5, left: 0, right: 0 })).unwrap_err();
        assert!(err.contains("--crop 5,5 leaves no pixels of a 10 x 10 frame"), "{err}");
    }
}
