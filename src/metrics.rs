//! The paper's scores (docs/method.md): the error e = 15 |y' - y|, MA (mean accuracy within six
//! error thresholds), MAE, and the best scores any model can reach where the data say so. Below
//! training (Shen et al.'s rounds pick levels by MA) and evaluation alike.

use crate::data;

/// Error thresholds of MA, in the unit of e = ERROR_SCALE |prediction - label|.
pub const THRESHOLDS: [f32; 6] = [1.5, 3.0, 7.5, 15.0, 30.0, 75.0];
/// The paper's error unit: e = 15 |y' - y| in label units (the authors' round 15 for the 15.06
/// steering ratio of [`data::STEERING_RATIO`]; we follow the paper so MA/MAE compare with it).
pub const ERROR_SCALE: f64 = 15.0;

/// Accuracy within each of [`THRESHOLDS`], in %: 100 P(e <= tau), e = 15 |y' - y|.
pub type Within = [f64; THRESHOLDS.len()];

/// Each frame's error e = 15 |y' - y|.
pub fn errors(predictions: &[f32], labels: &[f32]) -> Vec<f64> {
    predictions.iter().zip(labels).map(|(&p, &l)| ERROR_SCALE * (p as f64 - l as f64).abs()).collect()
}

/// One frame's share of MA: 100 x the share of [`THRESHOLDS`] its error e is within (MA is the
/// mean of these over the frames), so two models' MA differ by the mean of their frames' differences.
pub fn frame_ma(e: f64) -> f64 {
    100.0 * THRESHOLDS.iter().filter(|&&t| e <= t as f64).count() as f64 / THRESHOLDS.len() as f64
}

/// (MA, MAE, accuracy within each threshold): MA = the mean of the accuracies, MAE = mean e.
pub fn scores(predictions: &[f32], labels: &[f32]) -> (f64, f64, Within) {
    scores_of(&errors(predictions, labels))
}

/// [`scores`] of the frames' errors e.
pub fn scores_of(errors: &[f64]) -> (f64, f64, Within) {
    let n = errors.len().max(1) as f64;
    let within = THRESHOLDS.map(|t| 100.0 * errors.iter().filter(|&&e| e <= t as f64).count() as f64 / n);
    (within.iter().sum::<f64>() / within.len() as f64, errors.iter().sum::<f64>() / n, within)
}

/// The best clean scores any model can reach on some test frames, where their source says (the
/// synthetic set, whose labels depend on a lookahead its images do not show).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BestPossible {
    pub ma: f64,
    pub mae: f64,
}

/// The best MA and MAE any model reaches on frames whose image fits each of `possible[i]` (the
/// values its label could take, equally likely, ascending) when the truth is `labels[i]`: per
/// frame, the candidate that keeps the most of them within the thresholds gives the MA, their
/// median the MAE.
pub fn best_possible(possible: &[Vec<f32>], labels: &[f32]) -> BestPossible {
    let (best_for_ma, medians): (Vec<f32>, Vec<f32>) = possible
        .iter()
        .map(|values| {
            let kept = |c: f32| -> usize {
                let near =
                    |t: f32| values.iter().filter(|&&v| ERROR_SCALE * ((v - c).abs() as f64) <= t as f64).count();
                THRESHOLDS.iter().map(|&t| near(t)).sum()
            };
            let best = values.iter().copied().max_by_key(|&c| kept(c)).unwrap_or(0.0);
            (best, values.get(values.len() / 2).copied().unwrap_or(0.0))
        })
        .unzip();
    BestPossible { ma: scores(&best_for_ma, labels).0, mae: scores(&medians, labels).1 }
}

/// [`best_possible`] on frames `indices` of the synthetic set made from `seed`.
pub fn synthetic_best_possible(seed: u64, indices: impl Iterator<Item = usize>) -> BestPossible {
    use data::synthetic;
    let (possible, labels): (Vec<Vec<f32>>, Vec<f32>) = indices
        .map(|i| (synthetic::labels_over_lookahead(seed, i as u64, 101), synthetic::label(seed, i as u64)))
        .unzip();
    best_possible(&possible, &labels)
}

/// The mean absolute error of a second output (the throttle), in its own unit: no scale, no
/// thresholds (the paper's MA is steering's).
pub fn mean_absolute_error(predictions: &[f32], targets: &[f32]) -> f64 {
    let n = predictions.len().max(1) as f64;
    predictions.iter().zip(targets).map(|(&p, &t)| (p as f64 - t as f64).abs()).sum::<f64>() / n
}

/// (MA, MAE) of [`scores`].
pub fn metrics(predictions: &[f32], labels: &[f32]) -> (f64, f64) {
    let (ma, mae, _) = scores(predictions, labels);
    (ma, mae)
}
