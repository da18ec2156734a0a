//! The perturbation catalogue (docs/method.md): the 15 training ops with stable names (and the
//! four lighting changes of [`light`], which train only where `--ops` names them), the mapping
//! from intensity to parameters, the five Single-test levels per op, the six Combined cases,
//! the AutoJoin schedule, and the CPU reference of the GPU perturbation passes.
//!
//! Every perturbation is a [`Spec`], a fully resolved parameter set: that is what lets one
//! dispatch perturb a batch whose images each have their own op and intensity.

pub mod choice;
pub mod colour;
pub mod light;
pub mod reference;
pub mod rng;
pub mod unseen;

use crate::error::{Error, Result};
use light::Lighting;

/// Words of one [`Spec`] in a specs buffer.
pub const SPEC_WORDS: usize = std::mem::size_of::<Spec>() / 4;
/// Words of the schedule buffer ([`Schedule::words`]): 8 settings, then up to 20 op indices.
pub const SCHEDULE_WORDS: usize = 8 + MAX_SCHEDULE_OPS;
/// Ops a schedule draws from at most (all 19 fit).
pub const MAX_SCHEDULE_OPS: usize = 20;

/// Per-image parameters, laid out as `Spec` in `shaders/lib/perturb.wgsl`. Channel c (R, G, B,
/// H, S, V) becomes `round((1 - amount[c]) * v + amount[c] * target[c])`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Spec {
    pub amount: [f32; 6],
    pub target: [f32; 6],
    /// Odd Gaussian kernel width; 1 means no blur.
    pub blur_k: u32,
    /// Standard deviation in 0..255 units; 0 means no noise.
    pub noise_sigma: f32,
    /// k1 = k2 of the radial distortion; 0 means none.
    pub distort: f32,
    /// Key of this image's noise stream (and of its lighting's draws).
    pub noise_key: u32,
    /// A lighting change ([`Lighting::kind`]; 0 for none), applied last, at intensity `light_level`.
    pub light: u32,
    pub light_level: f32,
}

impl Spec {
    pub const IDENTITY: Spec = Spec {
        amount: [0.0; 6],
        target: [0.0; 6],
        blur_k: 1,
        noise_sigma: 0.0,
        distort: 0.0,
        noise_key: 0,
        light: 0,
        light_level: 0.0,
    };

    /// Whether applying it changes nothing (whatever its noise key).
    pub fn is_identity(&self) -> bool {
        Spec { noise_key: 0, ..*self } == Spec::IDENTITY
    }

    pub fn with_noise_key(self, noise_key: u32) -> Spec {
        Spec { noise_key, ..self }
    }

    /// As [`SPEC_WORDS`] words each, the layout of the specs buffer.
    pub fn words(specs: &[Spec]) -> Vec<u32> {
        bytemuck::cast_slice(specs).to_vec()
    }
}

/// The training ops: the paper's 15 and the four lighting changes, numbered as the GPU schedule
/// numbers them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Perturbation {
    /// Channel 0..6 (R, G, B, H, S, V) towards its lower bound.
    Darker(usize),
    /// Channel towards its upper bound.
    Lighter(usize),
    Noise,
    Blur,
    Distort,
    /// Not the paper's: only with `--ops` (docs/perturbations.md, Lighting).
    Light(Lighting),
}

const CHANNELS: [&str; 6] = ["r", "g", "b", "h", "s", "v"];

/// Single-test intensities per family, half a step inside the floor() of each mapping so that
/// float rounding cannot change the parameter (`shaders/perturb_schedule.wgsl` has the same).
pub const COLOUR_LEVELS: [f32; 5] = [0.02, 0.2, 0.5, 0.65, 1.0];
pub const BLUR_LEVELS: [f32; 5] = [0.005, 0.105, 0.305, 0.605, 1.005];
pub const NOISE_LEVELS: [f32; 5] = [0.0, 30.0 / 180.0, 80.0 / 180.0, 130.0 / 180.0, 1.0];
pub const DISTORT_LEVELS: [f32; 5] = [0.5 / 499.0, 9.5 / 499.0, 49.5 / 499.0, 199.5 / 499.0, 499.5 / 499.0];

impl Perturbation {
    /// The paper's 15, in schedule order: r_darker, r_lighter, g_darker, ..., v_lighter, noise,
    /// blur, distort. What training draws from and the Single suite tests unless told otherwise.
    pub const PAPER: [Perturbation; 15] = [
        Perturbation::Darker(0),
        Perturbation::Lighter(0),
        Perturbation::Darker(1),
        Perturbation::Lighter(1),
        Perturbation::Darker(2),
        Perturbation::Lighter(2),
        Perturbation::Darker(3),
        Perturbation::Lighter(3),
        Perturbation::Darker(4),
        Perturbation::Lighter(4),
        Perturbation::Darker(5),
        Perturbation::Lighter(5),
        Perturbation::Noise,
        Perturbation::Blur,
        Perturbation::Distort,
    ];
    /// The lighting changes as training ops (the `lighting` group of `--ops`, the lighting suite).
    pub const LIGHTING: [Perturbation; 4] = [
        Perturbation::Light(Lighting::Shadow),
        Perturbation::Light(Lighting::Glare),
        Perturbation::Light(Lighting::Night),
        Perturbation::Light(Lighting::Overexposure),
    ];
    /// Every op: the paper's 15, then the lighting changes.
    pub const ALL: [Perturbation; 19] = {
        let mut all = [Perturbation::Noise; 19];
        let mut i = 0;
        while i < 15 {
            all[i] = Perturbation::PAPER[i];
            i += 1;
        }
        while i < 19 {
            all[i] = Perturbation::LIGHTING[i - 15];
            i += 1;
        }
        all
    };

    pub fn index(self) -> u32 {
        Self::ALL.iter().position(|&o| o == self).expect("every op is in ALL") as u32
    }

    pub fn name(self) -> String {
        match self {
            Perturbation::Darker(c) => format!("{}_darker", CHANNELS[c]),
            Perturbation::Lighter(c) => format!("{}_lighter", CHANNELS[c]),
            Perturbation::Noise => "noise".into(),
            Perturbation::Blur => "blur".into(),
            Perturbation::Distort => "distort".into(),
            Perturbation::Light(l) => l.name().into(),
        }
    }

    pub fn by_name(name: &str) -> Option<Perturbation> {
        Perturbation::ALL.into_iter().find(|o| o.name() == name)
    }

    /// The ops `names` lists, each an op's name or a group (`paper`: the 15, `lighting`: the
    /// four), in order; a name listed twice (or in a group listed too) is refused.
    pub fn parse_set(names: &[String]) -> std::result::Result<Vec<Perturbation>, String> {
        let mut ops: Vec<Perturbation> = Vec::new();
        for name in names.iter().map(|n| n.trim()) {
            let group: Vec<Perturbation> = match name {
                "paper" => Perturbation::PAPER.to_vec(),
                "lighting" => Perturbation::LIGHTING.to_vec(),
                _ => vec![Perturbation::by_name(name).ok_or_else(|| {
                    let names: Vec<String> = Perturbation::ALL.iter().map(|o| o.name()).collect();
                    format!("unknown op {name:?}; valid: {}, or the groups paper, lighting", names.join(", "))
                })?],
            };
            for op in group {
                if ops.contains(&op) {
                    return Err(format!("{} is named twice", op.name()));
                }
                ops.push(op);
            }
        }
        Ok(ops)
    }

    /// The parameters at intensity `c` (docs/method.md). Darker moves a channel towards 0 (10 for
    /// V: no black images), lighter towards 255 (179 for H); noise sigma = 20 + 180c; blur
    /// k = floor(7 + 100c) made odd; distortion d = floor(1 + 499c); a lighting change at c.
    pub fn spec(self, c: f32) -> Spec {
        let mut s = Spec::IDENTITY;
        match self {
            Perturbation::Darker(ch) => {
                s.amount[ch] = c;
                s.target[ch] = if ch == 5 { 10.0 } else { 0.0 };
            }
            Perturbation::Lighter(ch) => {
                s.amount[ch] = c;
                s.target[ch] = if ch == 3 { 179.0 } else { 255.0 };
            }
            Perturbation::Noise => s.noise_sigma = 20.0 + 180.0 * c,
            Perturbation::Blur => s.blur_k = (7.0 + 100.0 * c).floor() as u32 | 1,
            Perturbation::Distort => s.distort = (1.0 + 499.0 * c).floor(),
            Perturbation::Light(l) => {
                s.light = l.kind();
                s.light_level = c;
            }
        }
        s
    }

    /// The five Single-test intensities: colour ratios {0.02, 0.2, 0.5, 0.65, 1}, blur
    /// k {7, 17, 37, 67, 107}, noise sigma {20, 50, 100, 150, 200}, distortion d {1, 10, 50, 200, 500};
    /// lighting at the `lighting` suite's severities.
    pub fn levels(self) -> [f32; 5] {
        match self {
            Perturbation::Darker(_) | Perturbation::Lighter(_) => COLOUR_LEVELS,
            Perturbation::Noise => NOISE_LEVELS,
            Perturbation::Blur => BLUR_LEVELS,
            Perturbation::Distort => DISTORT_LEVELS,
            Perturbation::Light(_) => light::LEVELS,
        }
    }
}

/// The six fixed Combined cases (docs/method.md, Perturbations, from the authors' code): signed shifts of
/// (B, G, R, H, S, V), blur k, noise sigma, distortion d.
pub const COMBINED: [([f32; 6], u32, f32, f32); 6] = [
    ([0.1156, 0.3475, -0.0944, 0.2432, -0.2079, 0.1453], 3, 6.0, 9.0),
    ([0.2956, -0.4068, 0.0336, -0.0455, -0.1582, -0.3621], 21, 4.0, 38.0),
    ([0.1039, -0.0920, 0.1419, -0.0018, -0.1695, -0.0597], 1, 4.0, 49.0),
    ([-0.2162, -0.0133, -0.2080, -0.3418, 0.0191, -0.1857], 3, 5.0, 4.0),
    ([0.2674, 0.0266, -0.1638, -0.3520, 0.2010, 0.0011], 27, 4.0, 0.0),
    ([0.3074, -0.0153, -0.5290, 0.2855, 0.4418, 0.0798], 15, 2.0, 21.0),
];

/// Combined case `case` (1..=6): a shift alpha < 0 scales a channel by (1 + alpha), alpha >= 0
/// moves it towards its maximum (180 for H, 255 otherwise) by alpha.
pub fn combined(case: usize) -> Result<Spec> {
    let (shifts, blur_k, noise_sigma, distort) = *COMBINED
        .get(case.wrapping_sub(1))
        .ok_or_else(|| Error::invalid(format!("there are 6 combined cases; {case} is not one")))?;
    let [b, g, r, h, s, v] = shifts;
    let mut spec = Spec { blur_k, noise_sigma, distort, ..Spec::IDENTITY };
    for (ch, alpha) in [r, g, b, h, s, v].into_iter().enumerate() {
        spec.amount[ch] = alpha.abs();
        spec.target[ch] = if alpha < 0.0 {
            0.0
        } else if ch == 3 {
            180.0
        } else {
            255.0
        };
    }
    Ok(spec)
}

/// A named perturbation a user can ask for: one of the 19 ops or `combined_1` ... `combined_6`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Named {
    Perturbation(Perturbation),
    Combined(usize),
}

impl Named {
    pub fn parse(name: &str) -> Result<Named> {
        if let Some(op) = Perturbation::by_name(name) {
            return Ok(Named::Perturbation(op));
        }
        if let Some(case) = name.strip_prefix("combined_").and_then(|n| n.parse::<usize>().ok())
            && (1..=6).contains(&case)
        {
            return Ok(Named::Combined(case));
        }
        Err(Error::invalid(format!("unknown perturbation {name:?}; valid names: {}", all_names().join(", "))))
    }

    pub fn spec(self, intensity: f32) -> Result<Spec> {
        match self {
            Named::Perturbation(op) => Ok(op.spec(intensity)),
            Named::Combined(case) => combined(case),
        }
    }
}

pub fn all_names() -> Vec<String> {
    Perturbation::ALL.iter().map(|o| o.name()).chain((1..=6).map(|c| format!("combined_{c}"))).collect()
}

/// Intensities a user may ask for (the training range is [0, 1]; up to 1.5 for exploration).
pub const INTENSITY_RANGE: std::ops::RangeInclusive<f32> = 0.0..=1.5;

pub fn check_intensity(c: f32) -> Result<()> {
    if !INTENSITY_RANGE.contains(&c) {
        return Err(Error::invalid(format!(
            "intensity {c} is outside the allowed range [{}, {}]",
            INTENSITY_RANGE.start(),
            INTENSITY_RANGE.end()
        )));
    }
    Ok(())
}

/// How training picks each image's perturbation (the GPU twin is `perturb_schedule.wgsl`).
#[derive(Clone, Debug, PartialEq)]
pub struct Schedule {
    pub seed: u32,
    /// Ops to draw from (the paper's 15 by default; `--ops` names others).
    pub ops: Vec<Perturbation>,
    /// Intensities uniform in [lo, hi); hi is the curriculum level c.
    pub lo: f32,
    pub hi: f32,
    /// `--no-fs`: ops at random instead of every block of n images (n ops) holding each once.
    pub random_ops: bool,
    /// `--no-ri`: intensities from the five Single levels instead of uniform.
    pub level_intensities: bool,
}

/// What one schedule pass draws for each image of the step (the uniform of the schedule kernel).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Draw {
    /// The schedule's op and intensity (AutoJoin, FSRI).
    Schedule,
    /// MaxUp copy `k`: a Single case (op, level) distinct from the image's other copies
    /// (uniform without replacement over the enabled ops' cases).
    MaxUpCopy(u32),
    /// AugMix op `slot` = (mixed image a, chain j, depth t) as `augmix_slot(a, j, t)`: a Single
    /// case uniform over the enabled ops' cases, or the identity past the chain's depth U{1,2,3}.
    AugMixOp(u32),
}

impl Draw {
    /// The four words of the schedule kernel's uniform.
    pub fn words(self) -> [u32; 4] {
        match self {
            Draw::Schedule => [0, 0, 0, 0],
            Draw::MaxUpCopy(k) => [1, k, 0, 0],
            Draw::AugMixOp(slot) => [2, slot, 0, 0],
        }
    }
}

/// Copies of each image MaxUp draws (Gong et al.'s m).
pub const MAXUP_COPIES: u32 = 4;
/// Draws before a MaxUp copy settles for a repeated case (a repeat is then vanishingly rare).
const MAXUP_TRIES: u32 = 16;

/// AugMix (Hendrycks et al. 2020): mixed images per clean one, chains per mixed image, and the
/// longest chain (each chain's depth is U{1, .., AUGMIX_DEPTH}).
pub const AUGMIX_IMAGES: usize = 2;
pub const AUGMIX_WIDTH: usize = 3;
pub const AUGMIX_DEPTH: usize = 3;
/// Schedule passes per AugMix step: one per (mixed image, chain, depth).
pub const AUGMIX_SLOTS: usize = AUGMIX_IMAGES * AUGMIX_WIDTH * AUGMIX_DEPTH;

/// The [`Draw::AugMixOp`] slot of mixed image `a`, chain `j`, depth `t`.
pub fn augmix_slot(a: usize, j: usize, t: usize) -> u32 {
    ((a * AUGMIX_WIDTH + j) * AUGMIX_DEPTH + t) as u32
}

/// Counter indices of image g's AugMix draws: g * 32 + one of these (the GPU twin is
/// `shaders/lib/schedule.wgsl`).
const AUGMIX_KEYS_PER_IMAGE: u32 = 32;
const AUGMIX_DEPTH_KEYS: u32 = AUGMIX_SLOTS as u32;
const AUGMIX_MIX_KEYS: u32 = AUGMIX_DEPTH_KEYS + (AUGMIX_IMAGES * AUGMIX_WIDTH) as u32;
const AUGMIX_WEIGHT_KEYS: u32 = AUGMIX_MIX_KEYS + AUGMIX_IMAGES as u32;
const _: () = assert!(AUGMIX_WEIGHT_KEYS + (AUGMIX_IMAGES * AUGMIX_WIDTH) as u32 <= AUGMIX_KEYS_PER_IMAGE);

fn augmix_key(seed: u32, epoch: u32, g: u32, k: u32) -> u32 {
    rng::rng_key(seed, rng::STREAM_AUGMIX ^ epoch, g * AUGMIX_KEYS_PER_IMAGE + k)
}

/// AugMix's mixing weights of mixed image `a` of image `g` (the step's stream index):
/// `[m, w_0, w_1, w_2]` with m ~ Beta(1, 1) = U[0, 1) and w ~ Dirichlet(1, 1, 1), drawn as
/// normalised exponentials (the GPU twin is `augmix_weights` in `shaders/augmix.wgsl`).
pub fn augmix_weights(seed: u32, epoch: u32, g: u32, a: u32) -> [f32; 4] {
    let m = rng::uniform(augmix_key(seed, epoch, g, AUGMIX_MIX_KEYS + a));
    let e: Vec<f32> = (0..AUGMIX_WIDTH as u32)
        .map(|j| {
            let u = rng::uniform(augmix_key(seed, epoch, g, AUGMIX_WEIGHT_KEYS + a * AUGMIX_WIDTH as u32 + j));
            -(1.0 - u).ln()
        })
        .collect();
    let sum = (e[0] + e[1] + e[2]).max(1e-30);
    [m, e[0] / sum, e[1] / sum, e[2] / sum]
}

/// AugMax's starting point of image `g` (the step's stream index): m ~ U[0, 1) and
/// q ~ U[0, 1)^3 (the GPU twin is `shaders/augmax_start.wgsl`).
pub fn augmax_start(seed: u32, epoch: u32, g: u32) -> (f32, [f32; AUGMIX_WIDTH]) {
    let m = rng::uniform(augmix_key(seed, epoch, g, AUGMIX_MIX_KEYS));
    let q = std::array::from_fn(|j| rng::uniform(augmix_key(seed, epoch, g, AUGMIX_WEIGHT_KEYS + j as u32)));
    (m, q)
}

/// Images AutoJoin-Fuse fuses in a batch of `batch`: a tenth, rounded up (none below 3, which
/// leaves no two others to fuse with).
pub fn fused_count(batch: u32) -> u32 {
    if batch < 3 { 0 } else { batch.div_ceil(10) }
}

/// AutoJoin-Fuse's plan of one step: `[i, j, k]` per image i of the batch, j and k the two other
/// images it is averaged with, or `[i, i, i]` when it is not fused (the GPU twin is
/// `shaders/fuse_plan.wgsl`).
pub fn fuse_plan(seed: u32, epoch: u32, step: u32, batch: u32) -> Vec<[u32; 3]> {
    let draw = |n: u32| {
        rng::pcg_hash(rng::rng_key(seed, rng::STREAM_FUSE ^ epoch, step.wrapping_mul(4 * batch).wrapping_add(n)))
    };
    let mut order: Vec<u32> = (0..batch).collect();
    let mut plan: Vec<[u32; 3]> = (0..batch).map(|i| [i, i, i]).collect();
    for s in 0..fused_count(batch) {
        let r = s + draw(s) % (batch - s);
        order.swap(s as usize, r as usize);
        let i = order[s as usize];
        let mut j = draw(batch + s) % (batch - 1);
        if j >= i {
            j += 1;
        }
        let mut k = draw(2 * batch + s) % (batch - 2);
        if k >= i.min(j) {
            k += 1;
        }
        if k >= i.max(j) {
            k += 1;
        }
        plan[i as usize] = [i, j, k];
    }
    plan
}

impl Schedule {
    pub fn autojoin(seed: u32) -> Schedule {
        Schedule {
            seed,
            ops: Perturbation::PAPER.to_vec(),
            lo: 0.0,
            hi: 0.0,
            random_ops: false,
            level_intensities: false,
        }
    }

    /// The [`SCHEDULE_WORDS`] words of the GPU schedule buffer for one step.
    pub fn words(&self, epoch: u32, step: u32, batch: u32) -> Vec<u32> {
        let mut w = vec![
            self.seed,
            epoch,
            step,
            batch,
            self.ops.len() as u32,
            self.random_ops as u32 | (self.level_intensities as u32) << 1,
            self.lo.to_bits(),
            self.hi.to_bits(),
        ];
        let mut enabled = [0u32; MAX_SCHEDULE_OPS];
        for (slot, op) in enabled.iter_mut().zip(&self.ops) {
            *slot = op.index();
        }
        w.extend(enabled);
        w
    }

    /// The schedule and (epoch, step, batch) back from [`Schedule::words`].
    pub fn from_words(w: &[u32; SCHEDULE_WORDS]) -> (Schedule, u32, u32, u32) {
        let count = (w[4] as usize).min(MAX_SCHEDULE_OPS);
        let ops = w[8..8 + count].iter().map(|&i| Perturbation::ALL[i as usize % Perturbation::ALL.len()]).collect();
        let schedule = Schedule {
            seed: w[0],
            ops,
            lo: f32::from_bits(w[6]),
            hi: f32::from_bits(w[7]),
            random_ops: w[5] & 1 != 0,
            level_intensities: w[5] & 2 != 0,
        };
        (schedule, w[1], w[2], w[3])
    }

    /// MaxUp's case of copy `copy` of image `g`: copies 0..=copy drawn in turn, each re-drawn
    /// while it repeats an earlier one (the GPU twin is `maxup_case` in the schedule kernel).
    fn maxup_case(&self, epoch: u32, g: u32, copy: u32) -> u32 {
        let cases = 5 * self.ops.len() as u32;
        let mut chosen = Vec::new();
        for t in 0..=copy {
            let mut c = 0;
            for a in 0..MAXUP_TRIES {
                c = rng::pcg_hash(rng::rng_key(self.seed, rng::STREAM_MAXUP ^ epoch, (g * 4 + t) * 16 + a)) % cases;
                if !chosen.contains(&c) {
                    break;
                }
            }
            chosen.push(c);
        }
        chosen[copy as usize]
    }

    /// The op of the enabled ops' Single case `case` (op slot * 5 + level), with its intensity.
    fn single_case(&self, case: u32) -> (Perturbation, f32) {
        let op = self.ops[(case / 5) as usize];
        (op, op.levels()[(case % 5) as usize])
    }

    /// AugMix's spec for `slot` of image `g` (see [`Draw::AugMixOp`]).
    fn augmix_spec(&self, epoch: u32, g: u32, slot: u32) -> Spec {
        let depth_of = AUGMIX_DEPTH as u32;
        let chain = slot / depth_of;
        let depth = 1 + rng::pcg_hash(augmix_key(self.seed, epoch, g, AUGMIX_DEPTH_KEYS + chain)) % depth_of;
        if slot % depth_of >= depth {
            return Spec::IDENTITY;
        }
        let case = rng::pcg_hash(augmix_key(self.seed, epoch, g, slot)) % (5 * self.ops.len() as u32);
        let (op, c) = self.single_case(case);
        op.spec(c).with_noise_key(rng::rng_key(self.seed, rng::STREAM_NOISE ^ epoch, g * AUGMIX_KEYS_PER_IMAGE + slot))
    }

    /// The op, intensity and noise key of image `i` of the batch at `step` of `epoch` under the
    /// schedule's own draw, or with `maxup_copy` that MaxUp copy's (CPU reference; AugMix's
    /// draws, which may be no op at all, are [`Schedule::specs`]').
    pub fn draw(&self, epoch: u32, step: u32, batch: u32, i: u32, maxup_copy: Option<u32>) -> (Perturbation, f32, u32) {
        use rng::*;
        let n = self.ops.len() as u32;
        let g = step * batch + i;
        if let Some(copy) = maxup_copy {
            let (op, c) = self.single_case(self.maxup_case(epoch, g, copy));
            return (op, c, rng_key(self.seed, STREAM_NOISE ^ epoch, g * 4 + copy));
        }
        let key = rng_key(self.seed, STREAM_INTENSITY ^ epoch, g);
        let slot = if self.random_ops { pcg_hash(key ^ STREAM_PERMUTATION) % n } else { self.shuffled(epoch, g, n) };
        let op = self.ops[slot as usize];
        let c = if self.level_intensities {
            op.levels()[(pcg_hash(key) % 5) as usize]
        } else {
            self.lo + (self.hi - self.lo) * uniform(key)
        };
        (op, c, rng_key(self.seed, STREAM_NOISE ^ epoch, g))
    }

    fn shuffled(&self, epoch: u32, g: u32, n: u32) -> u32 {
        let mut perm: Vec<u32> = (0..n).collect();
        let block = g / n;
        // Counter indices per block: 16 for the paper's 15 (as runs always drew), 32 beyond.
        let stride = if n > 16 { 32 } else { 16 };
        for i in (1..n).rev() {
            let r = rng::rng_key(self.seed, rng::STREAM_PERMUTATION ^ epoch, block * stride + i);
            perm.swap(i as usize, (r % (i + 1)) as usize);
        }
        perm[(g % n) as usize]
    }

    /// Specs of a whole batch for one draw (CPU reference of the schedule kernel).
    pub fn specs(&self, epoch: u32, step: u32, batch: u32, draw: Draw) -> Vec<Spec> {
        (0..batch)
            .map(|i| {
                let (op, c, key) = match draw {
                    Draw::AugMixOp(slot) => return self.augmix_spec(epoch, step * batch + i, slot),
                    Draw::Schedule => self.draw(epoch, step, batch, i, None),
                    Draw::MaxUpCopy(copy) => self.draw(epoch, step, batch, i, Some(copy)),
                };
                op.spec(c).with_noise_key(key)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_op_is_numbered_after_the_papers_15() {
        assert_eq!(&Perturbation::ALL[..15], &Perturbation::PAPER);
        assert_eq!(Perturbation::LIGHTING, Lighting::ALL.map(Perturbation::Light));
        let names: Vec<String> = Perturbation::ALL[15..].iter().map(|o| o.name()).collect();
        assert_eq!(names, ["shadow", "glare", "night", "overexposure"]);
        for (i, op) in Perturbation::ALL.into_iter().enumerate() {
            assert_eq!(op.index() as usize, i);
            assert_eq!(Perturbation::by_name(&op.name()), Some(op));
        }
        assert_eq!(Schedule::autojoin(1).ops, Perturbation::PAPER);
    }

    #[test]
    fn op_sets_take_names_and_groups_once_each() {
        let set = |names: &[&str]| Perturbation::parse_set(&names.iter().map(|n| n.to_string()).collect::<Vec<_>>());
        assert_eq!(set(&["paper", "lighting"]).unwrap(), Perturbation::ALL);
        assert_eq!(set(&["night", "blur"]).unwrap(), [Perturbation::Light(Lighting::Night), Perturbation::Blur]);
        assert!(set(&["lighting", "glare"]).unwrap_err().contains("glare is named twice"));
        let unknown = set(&["sunshine"]).unwrap_err();
        assert!(unknown.contains("\"sunshine\"") && unknown.contains("overexposure") && unknown.contains("paper"));
        // Every op's spec round-trips through a schedule's words.
        let mut s = Schedule::autojoin(3);
        s.ops = set(&["paper", "lighting"]).unwrap();
        let words: [u32; SCHEDULE_WORDS] = s.words(2, 1, 8).try_into().unwrap();
        assert_eq!(Schedule::from_words(&words).0, s);
        assert_eq!(Perturbation::Light(Lighting::Glare).spec(0.6).light, Lighting::Glare.kind());
        assert!(!Perturbation::Light(Lighting::Shadow).spec(0.0).is_identity(), "a lighting spec is listed");
    }
}
