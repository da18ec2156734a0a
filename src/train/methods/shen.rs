//! Shen et al. (NeurIPS 2021), gradient-free adversarial training over 9 image factors: R, G,
//! B, H, S, V at 10 levels (1..5 darker, strongest first; 6..10 lighter, weakest first), and
//! blur, noise, distortion at 5 levels (our Single levels). A round trains `--round-epochs`
//! epochs from the previous round's weights with a fresh Adam, each epoch one pass over the
//! clean training frames plus one copy per factor at its current level (10x the images; the
//! copies are perturbed on the GPU from the resident clean frames, each copy's noise keyed by
//! (frame, factor, level), so it is the same in every round). After a round each factor moves
//! to its hardest level: the one of lowest MA on a fixed 0.3 % of the training frames (one batch
//! at least). Every factor starts at level 1. The levels per round go to `levels.csv`.

use serde::{Deserialize, Serialize};

use super::{EpochEnd, Epochs, Facts, MethodState, Plan, Plans, Recipe};
use crate::error::Result;
use crate::input::InputStage;
use crate::models::{Net, Objective, Session, TRAIN};
use crate::ops::nn::loss::LossKind;
use crate::perturb::{COLOUR_LEVELS, Perturbation, Spec, rng};
use crate::train::{Section, TrainConfig};

pub struct Shen;

/// Shen et al.'s own settings: the `shen` section of `config.json`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShenSettings {
    /// Rounds of training, each ending in a choice of every factor's hardest level.
    pub rounds: usize,
    /// Epochs per round.
    pub round_epochs: usize,
}

impl Default for ShenSettings {
    /// 50 rounds (the code's value) of 20 epochs.
    fn default() -> Self {
        ShenSettings { rounds: 50, round_epochs: 20 }
    }
}

impl Section for ShenSettings {
    const NAME: &'static str = "shen";
    const FLAGS: &'static [(&'static str, &'static str)] = &[("--rounds", "rounds"), ("--round-epochs", "round_epochs")];
}

/// Factors: the six colour channels, then blur, noise, distortion.
pub const FACTORS: usize = 9;
/// The share of the training frames each round's choice of levels is measured on.
const PROBE_SHARE: f64 = 0.003;
const STREAM_SHEN: u32 = 0x7368_656e;

/// Levels factor `factor` takes.
pub fn level_count(factor: usize) -> u32 {
    if factor < 6 { 10 } else { 5 }
}

/// The perturbation of `factor` at `level` (1-based).
pub fn factor_spec(factor: usize, level: u32) -> Spec {
    if factor < 6 {
        if level <= 5 {
            Perturbation::Darker(factor).spec(COLOUR_LEVELS[(5 - level) as usize])
        } else {
            Perturbation::Lighter(factor).spec(COLOUR_LEVELS[(level - 6) as usize])
        }
    } else {
        let op = [Perturbation::Blur, Perturbation::Noise, Perturbation::Distort][factor - 6];
        op.spec(op.levels()[(level - 1) as usize])
    }
}

/// The lowest-MA level (1-based) of a factor's MA per level; ties go to the lower level.
pub fn hardest(ma_by_level: &[f64]) -> u32 {
    let mut best = 0;
    for (i, &ma) in ma_by_level.iter().enumerate() {
        if ma < ma_by_level[best] {
            best = i;
        }
    }
    best as u32 + 1
}

/// The levels now and after every round so far: the method's state between epochs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Levels {
    current: [u32; FACTORS],
    rounds: Vec<[u32; FACTORS]>,
}

impl Default for Levels {
    /// Every factor starts at level 1.
    fn default() -> Self {
        Levels { current: [1; FACTORS], rounds: Vec::new() }
    }
}

impl MethodState for Levels {
    fn check(&self) -> std::result::Result<(), String> {
        for levels in std::iter::once(&self.current).chain(&self.rounds) {
            if let Some(factor) = (0..FACTORS).find(|&k| !(1..=level_count(k)).contains(&levels[k])) {
                return Err(format!("factor {factor} at level {}, outside 1..={}", levels[factor], level_count(factor)));
            }
        }
        Ok(())
    }
}

/// Factor `factor`'s copy of `frame` at `level` (1-based): its noise keyed by frame, factor and
/// level alone, so a copy is the same image in every round.
fn copy_of(frame: usize, factor: usize, level: u32) -> Spec {
    let index = (frame as u32).wrapping_mul(16).wrapping_add(factor as u32).wrapping_mul(16).wrapping_add(level);
    let key = rng::rng_key(0, STREAM_SHEN, index);
    factor_spec(factor, level).with_noise_key(key)
}

/// MA of the network on `frames` (in batches of the input stage's) with every image perturbed
/// by `spec` (noise keyed per frame).
fn ma_under(session: &mut Session, input: &InputStage, frames: &[usize], spec: Spec, seed: u64) -> Result<f64> {
    let mut predictions = Vec::new();
    let mut labels = Vec::new();
    for (indices, real) in crate::data::padded_batches(frames, input.batch) {
        let specs: Vec<Spec> =
            indices.iter().map(|&f| spec.with_noise_key(rng::rng_key(seed as u32, STREAM_SHEN ^ 1, f as u32))).collect();
        input.set_batch(session, &indices)?;
        input.set_fixed_specs(session, &specs)?;
        session.evaluate()?;
        predictions.extend_from_slice(&session.read(session.net.angle)?[..real]);
        labels.extend(indices[..real].iter().map(|&f| input.labels[f]));
    }
    Ok(crate::metrics::metrics(&predictions, &labels).0)
}

impl Recipe for Shen {
    fn facts(&self) -> &'static Facts {
        &Facts {
            name: "shen",
            about: "Shen et al.: rounds over the clean set and 9 factor copies at their hardest levels, MSE by default",
            perturbs: false,
            curriculum: false,
            default_loss: LossKind::Mse,
            sections: &[ShenSettings::NAME],
            throttle: true,
        }
    }
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net> {
        config.backbone()?.net(batch, Objective::Regression, config.loss_kind(), false)
    }
    fn epochs(&self, config: &TrainConfig) -> Epochs {
        Epochs { total: config.shen.rounds * config.shen.round_epochs, selection_starts: 0 }
    }
    /// Whole rounds of `--round-epochs`, or one round of them all when fewer.
    fn fit_epochs(&self, config: &mut TrainConfig, epochs: usize) {
        let shen = &mut config.shen;
        if epochs >= shen.round_epochs {
            shen.rounds = epochs / shen.round_epochs;
        } else {
            (shen.rounds, shen.round_epochs) = (1, epochs.max(1));
        }
    }
    fn benchmark(&self, config: &mut TrainConfig) -> usize {
        // One round of three epochs: the second is a pass over the 10x set without the round's
        // choice of levels.
        config.shen = ShenSettings { rounds: 1, round_epochs: 3 };
        1
    }
}

impl Plans for Shen {
    type State = Levels;

    /// Each training frame clean and once per factor at its current level, shuffled.
    fn plan(&self, config: &TrainConfig, train: &[usize], epoch: usize, levels: &Levels) -> Plan {
        let images: Vec<(usize, Spec)> = train
            .iter()
            .flat_map(|&f| {
                let copies = (0..FACTORS).map(move |k| (f, copy_of(f, k, levels.current[k])));
                std::iter::once((f, Spec::IDENTITY)).chain(copies)
            })
            .collect();
        Plan::of_specs(&crate::train::shuffled(&images, config.seed, epoch), config.batch_size, TRAIN)
    }

    fn epoch_end(&self, end: EpochEnd<'_>, levels: &mut Levels) -> Result<()> {
        let EpochEnd { config, run, session, input, train, epoch } = end;
        let identity = vec![Spec::IDENTITY; input.batch];
        if (epoch + 1) % config.shen.round_epochs.max(1) == 0 {
            let count = ((train.len() as f64 * PROBE_SHARE).ceil() as usize).max(input.batch).min(train.len());
            let probe: Vec<usize> = crate::train::shuffled(train, config.seed ^ 0x5e4e, 0)[..count].to_vec();
            for factor in 0..FACTORS {
                let ma: Vec<f64> = (1..=level_count(factor))
                    .map(|l| ma_under(session, input, &probe, factor_spec(factor, l), config.seed))
                    .collect::<Result<_>>()?;
                levels.current[factor] = hardest(&ma);
            }
            levels.rounds.push(levels.current);
            let mut csv = String::from("round,r,g,b,h,s,v,blur,noise,distort\n");
            for (i, l) in levels.rounds.iter().enumerate() {
                let row: Vec<String> = l.iter().map(|v| v.to_string()).collect();
                csv += &format!("{},{}\n", i + 1, row.join(","));
            }
            crate::fsutil::write_atomic(&run.file(LEVELS), csv.as_bytes())?;
            // The next round starts from these weights with a fresh Adam.
            session.reset_optimizer()?;
        }
        // Validation sees clean frames.
        input.set_fixed_specs(session, &identity)
    }
}

/// The levels per round, in the run folder.
pub const LEVELS: &str = "levels.csv";

#[cfg(test)]
mod tests {
    use super::*;

    /// Colour level l is darker at intensity index 5 - l for l <= 5 (level 1 the strongest),
    /// lighter at index l - 6 above; the others are the Single levels in order.
    #[test]
    fn levels_map_to_the_factors_perturbations() {
        assert_eq!(factor_spec(0, 1), Perturbation::Darker(0).spec(1.0));
        assert_eq!(factor_spec(3, 5), Perturbation::Darker(3).spec(0.02));
        assert_eq!(factor_spec(5, 6), Perturbation::Lighter(5).spec(0.02));
        assert_eq!(factor_spec(2, 10), Perturbation::Lighter(2).spec(1.0));
        assert_eq!(factor_spec(6, 1).blur_k, 7);
        assert_eq!(factor_spec(7, 5).noise_sigma, 200.0);
        assert_eq!(factor_spec(8, 3).distort, 50.0);
        assert_eq!((0..FACTORS).map(level_count).sum::<u32>(), 75);
    }

    #[test]
    fn the_hardest_level_is_the_lowest_ma() {
        assert_eq!(hardest(&[50.0, 40.0, 45.0, 40.0, 60.0]), 2, "ties go to the lower level");
        assert_eq!(hardest(&[10.0]), 1);
    }

    /// An epoch holds each training frame once clean and once per factor at its level, in
    /// steps of the batch.
    #[test]
    fn an_epoch_holds_each_frame_clean_and_once_per_factor() {
        let config = TrainConfig { batch_size: 5, ..TrainConfig::default() };
        let levels = Levels { current: [3, 1, 10, 2, 2, 2, 5, 4, 1], rounds: vec![] };
        let train = [4usize, 9, 17];
        let plan = Plans::plan(&Shen, &config, &train, 2, &levels);
        assert_eq!(plan.steps.len(), 6);
        let mut seen = Vec::new();
        for step in &plan.steps {
            let crate::train::methods::Images::Fixed(specs) = &step.images else { panic!("Shen's steps have specs") };
            assert_eq!((step.frames.len(), specs.len(), step.program), (5, 5, TRAIN));
            seen.extend(step.frames.iter().zip(specs).map(|(&f, s)| (f, s.with_noise_key(0))));
        }
        let key = |(f, s): &(usize, Spec)| format!("{f} {s:?}");
        seen.sort_by_key(key);
        let mut want = Vec::new();
        for &f in &train {
            want.push((f, Spec::IDENTITY));
            want.extend((0..FACTORS).map(|k| (f, factor_spec(k, levels.current[k]))));
        }
        want.sort_by_key(key);
        assert_eq!(seen, want);
        assert_eq!(copy_of(17, 2, 10).with_noise_key(0), Perturbation::Lighter(2).spec(1.0));
        assert_ne!(copy_of(17, 7, 3).noise_key, copy_of(9, 7, 3).noise_key, "each copy its own noise");
    }

    /// A state out of range is refused, naming the factor; the start's state checks.
    #[test]
    fn levels_out_of_range_are_refused() {
        assert_eq!(Levels::default().check(), Ok(()));
        let bad = Levels { current: [1, 1, 1, 1, 1, 1, 6, 1, 1], rounds: vec![] };
        assert_eq!(bad.check().unwrap_err(), "factor 6 at level 6, outside 1..=5");
        let zero = Levels { current: [1; FACTORS], rounds: vec![[0; FACTORS]] };
        assert!(zero.check().is_err());
    }
}
