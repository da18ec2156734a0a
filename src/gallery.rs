//! The perturbation galleries: an image and what every training op (or every Unseen
//! corruption) makes of it, labelled, four to a row under a title — the paper's sample figure;
//! and each lighting change at every severity, a row each.

use crate::error::{Error, Result};
use crate::ops::Backend;
use crate::ops::augment::{perturb, unseen};
use crate::perturb::choice::Choice;
use crate::perturb::light::{LEVELS, Lighting};
use crate::perturb::rng::rng_key;
use crate::perturb::unseen::{Corruption, frost::Textures};
use crate::perturb::{Perturbation, Spec};
use crate::plot::{BLACK, CHAR_HEIGHT, Canvas, WHITE};

/// An HWC RGB u8 image of `width` x `height`.
pub struct Image<'a> {
    pub width: usize,
    pub height: usize,
    pub pixels: &'a [u8],
}

/// What one chosen perturbation (not a gallery) makes of the image, its noise or draws keyed
/// by `seed`; frost's textures from `frost_textures` (ImageNet-C's) or the project's own.
pub fn perturbed(
    backend: &mut Backend,
    image: &Image,
    choice: &Choice,
    seed: u32,
    frost_textures: Option<&std::path::Path>,
) -> Result<Vec<u8>> {
    let key = rng_key(seed, 0, 0);
    let mut result = match *choice {
        Choice::Training(named, intensity) => {
            let spec = named.spec(intensity)?.with_noise_key(key);
            perturb::apply(backend, image.height, image.width, &[image.pixels], &[spec])?
        }
        Choice::Unseen(Some(c), severity) => {
            let textures = Textures::load(frost_textures)?;
            unseen::apply(backend, image.height, image.width, &[image.pixels], &[(c, severity)], key, &textures)?
        }
        Choice::Unseen(None, _) => return Err(Error::invalid("name one corruption with --op, not the Unseen gallery")),
    };
    Ok(result.remove(0))
}

/// The clean image and the paper's 15 training ops at `intensity` (their noise keyed by `seed`).
pub fn training_ops(backend: &mut Backend, image: &Image, intensity: f32, seed: u32) -> Result<Canvas> {
    let mut specs = vec![Spec::IDENTITY];
    specs.extend(
        Perturbation::PAPER
            .iter()
            .enumerate()
            .map(|(i, op)| op.spec(intensity).with_noise_key(rng_key(seed, 0, i as u32))),
    );
    let images = vec![image.pixels; specs.len()];
    let results = perturb::apply(backend, image.height, image.width, &images, &specs)?;
    let names = std::iter::once("clean".to_string()).chain(Perturbation::PAPER.iter().map(|o| o.name()));
    let tiles: Vec<(String, &[u8])> = names.zip(results.iter().map(Vec::as_slice)).collect();
    Ok(canvas(image, &format!("autojoin perturbations at intensity {intensity}"), &tiles, 4))
}

/// A row per lighting change: the clean image, then severities 1 to 5 (each image's draws keyed
/// by `seed` and its row, the same at every severity, as the `lighting` suite keys a frame).
pub fn lighting(backend: &mut Backend, image: &Image, seed: u32) -> Result<Canvas> {
    let mut specs = Vec::new();
    let mut names = Vec::new();
    for (row, l) in Lighting::ALL.into_iter().enumerate() {
        specs.push(Spec::IDENTITY);
        names.push(if row == 0 { "clean".to_string() } else { String::new() });
        for (s, t) in LEVELS.into_iter().enumerate() {
            specs.push(Perturbation::Light(l).spec(t).with_noise_key(rng_key(seed, 0, row as u32)));
            names.push(format!("{}@{}", l.name(), s + 1));
        }
    }
    let images = vec![image.pixels; specs.len()];
    let results = perturb::apply(backend, image.height, image.width, &images, &specs)?;
    let tiles: Vec<(String, &[u8])> = names.into_iter().zip(results.iter().map(Vec::as_slice)).collect();
    Ok(canvas(image, "Lighting at severities 1 to 5", &tiles, 1 + LEVELS.len()))
}

/// The clean image and the eight Unseen corruptions at `severity` (their draws keyed by `seed`).
pub fn unseen_corruptions(
    backend: &mut Backend,
    image: &Image,
    severity: u32,
    seed: u32,
    textures: &Textures,
) -> Result<Canvas> {
    let cases: Vec<(Corruption, u32)> = Corruption::ALL.iter().map(|&c| (c, severity)).collect();
    let images = vec![image.pixels; cases.len()];
    let results = unseen::apply(backend, image.height, image.width, &images, &cases, rng_key(seed, 0, 0), textures)?;
    let names = std::iter::once("clean".to_string()).chain(Corruption::ALL.iter().map(|c| c.name().to_string()));
    let pictures = std::iter::once(image.pixels).chain(results.iter().map(Vec::as_slice));
    let tiles: Vec<(String, &[u8])> = names.zip(pictures).collect();
    Ok(canvas(image, &format!("Unseen corruptions at severity {severity}"), &tiles, 4))
}

/// Labelled tiles of the image's size, `cols` to a row, under a title (twice the scale for
/// images 300 pixels wide or more).
fn canvas(image: &Image, title: &str, tiles: &[(String, &[u8])], cols: usize) -> Canvas {
    let (width, height) = (image.width, image.height);
    let scale = if width >= 300 { 2 } else { 1 };
    let (gap, label) = (6, CHAR_HEIGHT * scale + 6);
    let top = 2 * CHAR_HEIGHT * scale + 10;
    let rows = tiles.len().div_ceil(cols);
    let mut canvas = Canvas::new(cols * (width + gap) + gap, top + rows * (height + label + gap) + gap, WHITE);
    canvas.text(gap, 6, title, BLACK, 2 * scale);
    for (i, (name, img)) in tiles.iter().enumerate() {
        let x = gap + (i % cols) * (width + gap);
        let y = top + (i / cols) * (height + label + gap);
        canvas.blit(x, y, width, height, img);
        canvas.text(x, y + height + 3, name, BLACK, scale);
    }
    canvas
}
