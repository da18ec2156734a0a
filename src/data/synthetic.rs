//! The built-in synthetic driving set: road scenes rendered from a pinhole camera above a ground
//! plane, labelled with the steering a pure-pursuit driver would apply.
//!
//! Per frame (all from the frame's own seed, so frames are independent of thread order): the
//! lane centre the car follows is p(z) = offset + heading z + curvature z^2 / 2 + rate z^3 / 6
//! metres to the right at distance z ahead; the road is two lanes around it with solid, dashed
//! or no markings, shoulders, and grass, dirt or sand beyond; the sky is a gradient over a ridge
//! of hills; tree shadows fall across the road; colours and light vary. The label is the front
//! wheel angle of pure pursuit towards the lane centre at a lookahead distance L:
//! delta = atan(2 wheelbase p(L) / L^2), in degrees, which is the steering-wheel angle divided by
//! the steering ratio 15.06, i.e. the label unit. Curvature is drawn from a Laplace law, so most
//! frames are gentle with long tails of sharp turns, as in real driving.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Frames SullyChen's camera records, and the network's input size.
pub const SULLYCHEN_SIZE: (usize, usize) = (455, 256);

const WHEELBASE: f32 = 2.7;
const LANE_WIDTH: f32 = 3.6;
/// Metres ahead of the point pure pursuit steers to, drawn per frame and not shown in the image.
const LOOKAHEAD: std::ops::Range<f32> = 8.0..14.0;

#[derive(Clone, Debug)]
struct Scene {
    offset: f32,
    heading: f32,
    curvature: f32,
    rate: f32,
    lookahead: f32,
    camera_height: f32,
    pitch: f32,
    /// Focal length in units of the image width (same field of view at every resolution).
    focal: f32,
    asphalt: [f32; 3],
    marking: [f32; 3],
    centre_line: u8, // 0 none, 1 dashed, 2 solid
    edge_lines: bool,
    shoulder: [f32; 3],
    terrain: [f32; 3],
    terrain_grain: f32,
    sky_low: [f32; 3],
    sky_high: [f32; 3],
    hills: [f32; 3],
    hill_waves: [(f32, f32, f32); 3],
    light: f32,
    tint: [f32; 3],
    shadow_density: f32,
    noise_seed: u32,
}

fn laplace(rng: &mut StdRng, scale: f32) -> f32 {
    let u: f32 = rng.random_range(-0.5..0.5);
    -scale * u.signum() * (1.0 - 2.0 * u.abs()).max(1e-7).ln()
}

fn gauss(rng: &mut StdRng, sigma: f32) -> f32 {
    let u1: f32 = rng.random_range(1e-7..1.0);
    let u2: f32 = rng.random();
    sigma * (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

fn colour(rng: &mut StdRng, base: [f32; 3], spread: f32) -> [f32; 3] {
    let k: f32 = rng.random_range(1.0 - spread..1.0 + spread);
    base.map(|c| (c * k * rng.random_range(0.92..1.08)).clamp(0.0, 255.0))
}

impl Scene {
    fn draw(rng: &mut StdRng) -> Scene {
        let terrain_kind = rng.random_range(0..3);
        let terrain = match terrain_kind {
            0 => colour(rng, [70.0, 120.0, 50.0], 0.3),    // grass
            1 => colour(rng, [120.0, 95.0, 70.0], 0.25),   // dirt
            _ => colour(rng, [200.0, 180.0, 135.0], 0.15), // sand
        };
        let grey = rng.random_range(55.0..125.0);
        Scene {
            offset: gauss(rng, 0.3),
            heading: gauss(rng, 0.025),
            curvature: laplace(rng, 0.006).clamp(-0.06, 0.06),
            rate: gauss(rng, 0.0003),
            lookahead: rng.random_range(LOOKAHEAD),
            camera_height: rng.random_range(1.3..1.6),
            pitch: rng.random_range(0.03..0.09),
            focal: rng.random_range(0.8..0.95),
            asphalt: colour(rng, [grey, grey, grey * 1.03], 0.05),
            marking: if rng.random_bool(0.3) { [230.0, 190.0, 60.0] } else { [235.0, 235.0, 230.0] },
            centre_line: rng.random_range(0..3),
            edge_lines: rng.random_bool(0.7),
            shoulder: colour(rng, [140.0, 130.0, 115.0], 0.2),
            terrain,
            terrain_grain: rng.random_range(0.1..0.35),
            sky_low: colour(rng, [200.0, 215.0, 230.0], 0.1),
            sky_high: colour(rng, [90.0, 140.0, 210.0], 0.2),
            hills: colour(rng, [90.0, 110.0, 100.0], 0.3),
            hill_waves: [0, 1, 2].map(|i| {
                (
                    rng.random_range(0.01..0.06) / (i + 1) as f32,
                    rng.random_range(1.0..4.0) * (i + 1) as f32,
                    rng.random_range(0.0..6.3),
                )
            }),
            light: rng.random_range(0.6..1.25),
            tint: [rng.random_range(0.9..1.1), rng.random_range(0.93..1.07), rng.random_range(0.88..1.12)],
            shadow_density: if rng.random_bool(0.5) { rng.random_range(0.0..0.45) } else { 0.0 },
            noise_seed: rng.random(),
        }
    }

    /// Lane centre, metres to the right, at distance z ahead.
    fn path(&self, z: f32) -> f32 {
        self.offset + self.heading * z + self.curvature * z * z / 2.0 + self.rate * z * z * z / 6.0
    }

    /// Pure-pursuit front-wheel angle in degrees (positive: steer right).
    fn steering_degrees(&self) -> f32 {
        self.steering_degrees_at(self.lookahead)
    }

    fn steering_degrees_at(&self, lookahead: f32) -> f32 {
        let l = lookahead;
        (2.0 * WHEELBASE * self.path(l) / (l * l)).atan().to_degrees()
    }

    /// The labels at `n` lookaheads spread evenly over [`LOOKAHEAD`], ascending.
    fn labels_over_lookahead(&self, n: usize) -> Vec<f32> {
        let step = (LOOKAHEAD.end - LOOKAHEAD.start) / n as f32;
        let mut labels: Vec<f32> =
            (0..n).map(|k| self.steering_degrees_at(LOOKAHEAD.start + (k as f32 + 0.5) * step)).collect();
        labels.sort_by(f32::total_cmp);
        labels
    }
}

fn scene(seed: u64, index: u64) -> Scene {
    Scene::draw(&mut StdRng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ index))
}

/// The labels frame `index` of the set made from `seed` would carry at `n` lookaheads spread
/// evenly over the range frames draw theirs from, ascending. The lookahead is the one input of
/// the label the image does not show, so its image fits each of these equally well: no model
/// can tell them apart, which bounds the accuracy any model reaches on this set.
pub fn labels_over_lookahead(seed: u64, index: u64, n: usize) -> Vec<f32> {
    scene(seed, index).labels_over_lookahead(n)
}

/// The label of frame `index` of the set made from `seed`, without rendering its image.
/// A plausible throttle for a frame that steers `label` (road-wheel degrees), in [0, 1]: a
/// driver eases off in bends, from 0.6 on the straight to 0.2 at 8 degrees and beyond.
pub fn throttle(label: f32) -> f32 {
    (0.6 - 0.05 * label.abs()).max(0.2)
}

pub fn label(seed: u64, index: u64) -> f32 {
    scene(seed, index).steering_degrees()
}

fn hash2(seed: u32, x: i32, y: i32) -> f32 {
    let h = crate::perturb::rng::rng_key(seed, x as u32, y as u32);
    (h >> 8) as f32 / 16_777_216.0
}

/// Smooth value noise in [0, 1) on a unit lattice.
fn value_noise(seed: u32, x: f32, y: f32) -> f32 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (ix, iy) = (x0 as i32, y0 as i32);
    let a = hash2(seed, ix, iy) + (hash2(seed, ix + 1, iy) - hash2(seed, ix, iy)) * sx;
    let b = hash2(seed, ix, iy + 1) + (hash2(seed, ix + 1, iy + 1) - hash2(seed, ix, iy + 1)) * sx;
    a + (b - a) * sy
}

/// 1 inside [-half, half] around 0, fading over `soft` at the edges (anti-aliasing by footprint).
fn band(d: f32, half: f32, soft: f32) -> f32 {
    (((half - d.abs()) / soft.max(1e-4)) + 0.5).clamp(0.0, 1.0)
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [0, 1, 2].map(|i| a[i] + (b[i] - a[i]) * t)
}

fn shade(scene: &Scene, x: f32, z: f32, footprint: f32) -> [f32; 3] {
    let s = scene.noise_seed;
    let road_centre = scene.path(z) - LANE_WIDTH / 2.0;
    let d = x - road_centre;
    let grain = value_noise(s, x * 2.0, z * 0.5) * 0.6 + value_noise(s ^ 1, x * 8.0, z * 2.0) * 0.4;
    let terrain = scene.terrain.map(|c| c * (1.0 - scene.terrain_grain + 2.0 * scene.terrain_grain * grain));
    let shoulder = scene.shoulder.map(|c| c * (0.85 + 0.3 * grain));
    let asphalt = scene.asphalt.map(|c| c * (0.93 + 0.14 * value_noise(s ^ 2, x * 6.0, z * 3.0)));
    let mut c = mix(terrain, shoulder, band(d, LANE_WIDTH + 1.2, footprint));
    c = mix(c, asphalt, band(d, LANE_WIDTH, footprint));
    let line = 0.15f32.max(footprint * 0.5);
    // Thin lines get fainter when narrower than a pixel: their area, not a shimmering stripe.
    let fade = (0.15 / footprint.max(0.15)).min(1.0);
    if scene.edge_lines {
        let edge = band(d.abs() - (LANE_WIDTH - 0.25), line / 2.0, footprint) * fade;
        c = mix(c, scene.marking, edge);
    }
    let centre = match scene.centre_line {
        1 => ((z / 3.0).rem_euclid(4.0) < 1.6) as u8 as f32,
        2 => 1.0,
        _ => 0.0,
    };
    c = mix(c, scene.marking, band(d, line / 2.0, footprint) * centre * fade);
    if scene.shadow_density > 0.0 {
        let shadow = value_noise(s ^ 3, x * 0.25, z * 0.12);
        let dark = ((shadow - (1.0 - scene.shadow_density)) * 8.0).clamp(0.0, 1.0);
        c = c.map(|v| v * (1.0 - 0.5 * dark));
    }
    c
}

/// Render frame `index` of the set made from `seed` at `width` x `height`: HWC RGB u8 and its
/// label (front-wheel degrees = steering-wheel degrees / 15.06).
pub fn render(seed: u64, index: u64, width: usize, height: usize) -> (Vec<u8>, f32) {
    render_from(seed, index, width, height, 0.0)
}

/// [`render`] from a camera `lateral` metres right of the car's centre (a side camera: the
/// label stays the car's).
pub fn render_from(seed: u64, index: u64, width: usize, height: usize, lateral: f32) -> (Vec<u8>, f32) {
    let mut scene = scene(seed, index);
    let label = scene.steering_degrees();
    scene.offset -= lateral;
    let mut out = Vec::with_capacity(width * height * 3);
    let f = scene.focal * width as f32;
    // The same vertical field of view at every size: 455x256 frames squashed to 200x66 show the
    // scene a 200x66 render shows.
    let aspect = (SULLYCHEN_SIZE.1 as f32 / SULLYCHEN_SIZE.0 as f32) / (height as f32 / width as f32);
    let (cx, cy) = (width as f32 / 2.0, height as f32 * 0.45);
    let (sin_p, cos_p) = scene.pitch.sin_cos();
    for v in 0..height {
        for u in 0..width {
            let x = (u as f32 + 0.5 - cx) / f;
            let y = (v as f32 + 0.5 - cy) / f * aspect;
            let down = y * cos_p + sin_p;
            let forward = cos_p - y * sin_p;
            let mut c = if down > 1e-4 {
                let t = scene.camera_height / down;
                let (gx, gz) = (t * x, t * forward);
                let footprint = t / f * aspect.max(1.0);
                let c = shade(&scene, gx, gz, footprint);
                // Atmospheric perspective: far ground fades towards the horizon colour.
                mix(c, scene.sky_low, (gz / 250.0).min(0.85))
            } else {
                let elevation = -down / (x * x + forward * forward).sqrt();
                let azimuth = x.atan2(forward);
                let ridge: f32 =
                    scene.hill_waves.iter().map(|&(a, fr, ph)| a * (1.0 + (fr * azimuth + ph).sin())).sum();
                if elevation < ridge {
                    mix(scene.hills, scene.sky_low, 0.35 + 0.4 * (elevation / ridge.max(1e-3)))
                } else {
                    mix(scene.sky_low, scene.sky_high, (elevation * 4.0).min(1.0))
                }
            };
            c = [0, 1, 2].map(|i| c[i] * scene.light * scene.tint[i]);
            out.extend(c.map(|v| v.round().clamp(0.0, 255.0) as u8));
        }
    }
    (out, label)
}

/// Render `count` frames on all cores.
pub fn render_many(seed: u64, count: usize, width: usize, height: usize) -> (Vec<u8>, Vec<f32>) {
    render_range(seed, 0, count, width, height)
}

/// Frames `first .. first + count` of the set `render_many` makes, on all cores.
pub fn render_range(seed: u64, first: usize, count: usize, width: usize, height: usize) -> (Vec<u8>, Vec<f32>) {
    render_range_from(seed, first, count, (width, height), 0.0)
}

/// [`render_range`] from a camera `lateral` metres right of the car's centre.
pub fn render_range_from(
    seed: u64,
    first: usize,
    count: usize,
    (width, height): (usize, usize),
    lateral: f32,
) -> (Vec<u8>, Vec<f32>) {
    let frame = width * height * 3;
    let mut images = vec![0u8; count * frame];
    let mut labels = vec![0f32; count];
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(count.max(1));
    let per = count.div_ceil(threads.max(1)).max(1);
    std::thread::scope(|s| {
        for ((chunk, labels), t) in images.chunks_mut(per * frame).zip(labels.chunks_mut(per)).zip(0..) {
            s.spawn(move || {
                for (i, (img, label)) in chunk.chunks_mut(frame).zip(labels.iter_mut()).enumerate() {
                    let (pixels, l) = render_from(seed, (first + t * per + i) as u64, width, height, lateral);
                    img.copy_from_slice(&pixels);
                    *label = l;
                }
            });
        }
    });
    (images, labels)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_over_the_lookahead_follow_the_path_by_hand() {
        let mut scene = scene(3, 5);
        (scene.heading, scene.rate) = (0.0, 0.0);
        // A constant curvature: pure pursuit steers atan(wheelbase curvature) at any lookahead.
        (scene.offset, scene.curvature) = (0.0, 0.01);
        let exact = (2.7f32 * 0.01).atan().to_degrees();
        assert!((exact - 1.54661).abs() < 1e-4);
        assert!(scene.labels_over_lookahead(7).iter().all(|&l| (l - exact).abs() < 1e-5));
        // An offset alone: atan(2 wheelbase offset / L^2), so 3 lookaheads are 9, 11 and 13 m.
        (scene.offset, scene.curvature) = (0.5, 0.0);
        let by_hand = [13.0f32, 11.0, 9.0].map(|l| (2.0 * 2.7 * 0.5 / (l * l)).atan().to_degrees());
        assert!((by_hand[0] - 0.91530).abs() < 1e-4, "{by_hand:?}");
        let labels = scene.labels_over_lookahead(3);
        assert!(labels.iter().zip(by_hand).all(|(a, b)| (a - b).abs() < 1e-5), "{labels:?} vs {by_hand:?}");
    }

    #[test]
    fn a_frames_label_lies_among_its_labels_over_the_lookahead() {
        for index in 0..50 {
            let (_, label) = render(11, index, 8, 4);
            assert_eq!(label, super::label(11, index));
            let over = labels_over_lookahead(11, index, 101);
            assert!(over.windows(2).all(|w| w[0] <= w[1]));
            let (lo, hi) = (over[0], over[100]);
            let slack = (hi - lo) / 50.0 + 1e-6;
            assert!(lo - slack <= label && label <= hi + slack, "frame {index}: {label} outside {lo}..{hi}");
        }
    }
}
