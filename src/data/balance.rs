//! `--balance BINS`: each epoch's training frames drawn so that angle bins come evenly. A
//! recording is mostly near-zero angles, and a model trained on it as recorded learns to drive
//! straight; here every bin that holds frames gives the same share of the epoch, a rare bin's
//! frames repeated at most `repeat` times each, a frequent bin's drawn without repeats. Seeded
//! by the run's seed and the epoch, and keeping no state, so a resumed run draws what a straight
//! run would.

use rand::SeedableRng;
use rand::seq::SliceRandom;

/// The most bins `--balance` takes (a bin per few frames would balance nothing).
pub const MAX_BINS: usize = 1000;

/// Equal-width angle bins over the labels' range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bins {
    pub count: usize,
    pub min: f32,
    pub width: f32,
}

impl Bins {
    /// `count` bins from the least to the greatest of `labels`.
    pub fn over(labels: impl Iterator<Item = f32> + Clone, count: usize) -> Bins {
        let (min, max) = labels.fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
        let min = if min.is_finite() { min } else { 0.0 };
        Bins { count, min, width: ((max - min) / count as f32).max(1e-6) }
    }

    /// The bin of `label` (the greatest label in the last bin).
    pub fn of(&self, label: f32) -> usize {
        (((label - self.min) / self.width).max(0.0) as usize).min(self.count - 1)
    }

    /// How many of `labels` fall in each bin.
    pub fn histogram(&self, labels: impl Iterator<Item = f32>) -> Vec<usize> {
        let mut counts = vec![0; self.count];
        for l in labels {
            counts[self.of(l)] += 1;
        }
        counts
    }
}

/// Epoch `epoch`'s frames from `train` (indices into `labels`), balanced over `bins` bins with
/// no frame drawn more than `repeat` (at least 1) times, shuffled. Every bin that holds frames gives
/// `train.len() / bins-that-hold-frames` of them (rounded up), or all it can under `repeat`.
pub fn balanced(train: &[usize], labels: &[f32], bins: usize, repeat: f32, seed: u64, epoch: usize) -> Vec<usize> {
    let grid = Bins::over(train.iter().map(|&i| labels[i]), bins);
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); bins];
    for &i in train {
        members[grid.of(labels[i])].push(i);
    }
    let filled = members.iter().filter(|m| !m.is_empty()).count().max(1);
    let share = train.len().div_ceil(filled);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0xba1a_5ced ^ (epoch as u64).wrapping_mul(0x9E37_79B9));
    let mut out = Vec::with_capacity(share * filled);
    for mut frames in members.into_iter().filter(|m| !m.is_empty()) {
        let cap = (frames.len() as f64 * repeat as f64).floor() as usize;
        let want = share.min(cap);
        // Whole rounds of the bin's frames, then a random part of one more.
        for _ in 0..want / frames.len() {
            out.extend_from_slice(&frames);
        }
        frames.shuffle(&mut rng);
        out.extend_from_slice(&frames[..want % frames.len()]);
    }
    out.shuffle(&mut rng);
    out
}

/// The bins `data stats` shows the recorded labels in when no `--balance` gives others.
pub const STATS_BINS: usize = 15;

/// What `--balance bins --balance-repeat repeat` (where given) and `--flip flip` make of
/// `labels` in one epoch: each bin's frames before and after, side by side with bars
/// (`autojoin data stats --balance ... --flip ...`). A flip mirrors a frame's angle with
/// probability `flip`, so the after column counts each drawn frame's expected share in each bin.
pub fn histograms_text(labels: &[f32], balance: Option<(usize, f32)>, flip: f32) -> String {
    let all: Vec<usize> = (0..labels.len()).collect();
    let (bins, epoch) = match balance {
        Some((bins, repeat)) => (bins, balanced(&all, labels, bins, repeat, 0, 0)),
        None => (STATS_BINS, all),
    };
    // With flips, the bins cover the mirrored angles too.
    let mirrored = labels.iter().map(|&l| -l).filter(|_| flip > 0.0);
    let grid = Bins::over(labels.iter().copied().chain(mirrored), bins);
    let before = grid.histogram(labels.iter().copied());
    let mut expected = vec![0.0f64; bins];
    for &i in &epoch {
        expected[grid.of(labels[i])] += 1.0 - flip as f64;
        expected[grid.of(-labels[i])] += flip as f64;
    }
    let after: Vec<usize> = expected.iter().map(|c| c.round() as usize).collect();
    let peak = before.iter().chain(&after).copied().max().unwrap_or(1).max(1);
    let bar = |c: usize| format!("{:<25}", "#".repeat((c * 25).div_ceil(peak)));
    let mut settings = Vec::new();
    if let Some((bins, repeat)) = balance {
        settings.push(format!("--balance {bins} --balance-repeat {repeat}"));
    }
    if flip > 0.0 {
        settings.push(format!("--flip {flip} (after: each bin's expected count)"));
    }
    let mut s = format!(
        "{}: an epoch of {} frames drawn from {} (all frames here; training draws from its split)\n{:>9}    {:>9} \
         {:>7} {:<25} {:>7}\n",
        settings.join(", "),
        epoch.len(),
        labels.len(),
        "angle",
        "",
        "before",
        "",
        "after"
    );
    for (i, (&b, &a)) in before.iter().zip(&after).enumerate() {
        let lo = grid.min + i as f32 * grid.width;
        s += &format!("{:>9.2} .. {:>9.2} {b:>7} {} {a:>7} {}\n", lo, lo + grid.width, bar(b), bar(a));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 100 frames: 90 near zero, 6 on the left, 4 on the right (what a recording looks like).
    fn recording() -> Vec<f32> {
        let mut labels = vec![0.01; 90];
        labels.extend([-1.0; 6]);
        labels.extend([1.0; 4]);
        labels
    }

    #[test]
    fn a_balanced_epoch_draws_bins_evenly_within_the_repeat_cap() {
        let labels = recording();
        let train: Vec<usize> = (0..labels.len()).collect();
        // Three bins, all holding frames: a share of 34 each. The left bin (6 frames) may give
        // 6 x 5 = 30, the right (4) 20, the centre 34 of its 90 without repeats.
        let epoch = balanced(&train, &labels, 3, 5.0, 7, 0);
        let grid = Bins::over(labels.iter().copied(), 3);
        let histogram = grid.histogram(epoch.iter().map(|&i| labels[i]));
        assert_eq!(histogram, vec![30, 34, 20]);
        let mut counts = vec![0; labels.len()];
        for &i in &epoch {
            counts[i] += 1;
        }
        assert!(counts[..90].iter().all(|&c| c <= 1), "a frequent bin's frame repeated");
        assert!(counts[90..].iter().all(|&c| c == 5), "every rare frame drawn its 5 times: {:?}", &counts[90..]);
        // Without room to repeat, a rare bin gives what it has.
        let once = balanced(&train, &labels, 3, 1.0, 7, 0);
        assert_eq!(grid.histogram(once.iter().map(|&i| labels[i])), vec![6, 34, 4]);
    }

    #[test]
    fn epochs_differ_and_repeat_by_seed() {
        let labels = recording();
        let train: Vec<usize> = (0..labels.len()).collect();
        let a = balanced(&train, &labels, 3, 4.0, 1, 0);
        assert_eq!(a, balanced(&train, &labels, 3, 4.0, 1, 0), "the same seed and epoch, the same frames");
        assert_ne!(a, balanced(&train, &labels, 3, 4.0, 1, 1), "another epoch draws other frames");
        // A fractional cap: 4 frames x 2.5 = 10 draws, each frame 2 or 3 times.
        let b = balanced(&train, &labels, 3, 2.5, 1, 0);
        let right = b.iter().filter(|&&i| i >= 96).count();
        assert_eq!(right, 10);
        // Only the training frames are drawn.
        let half: Vec<usize> = (0..50).collect();
        assert!(balanced(&half, &labels, 4, 4.0, 1, 0).iter().all(|&i| i < 50));
    }

    #[test]
    fn the_stats_text_shows_both_histograms() {
        let counts = |text: &str| -> Vec<(String, String)> {
            let rows: Vec<Vec<&str>> = text.lines().skip(2).map(|l| l.split_whitespace().collect()).collect();
            rows.iter().map(|r| (r[3].to_string(), r.iter().rev().nth(1).unwrap().to_string())).collect()
        };
        let pairs = |p: &[(&str, &str)]| -> Vec<(String, String)> {
            p.iter().map(|(a, b)| (a.to_string(), b.to_string())).collect()
        };
        let text = histograms_text(&recording(), Some((3, 5.0)), 0.0);
        assert!(text.contains("an epoch of 84 frames drawn from 100"), "{text}");
        assert_eq!(counts(&text), pairs(&[("6", "30"), ("90", "34"), ("4", "20")]), "{text}");
        // Half the frames mirrored: the sides' 6 and 4 become 5 and 5 in expectation.
        let text = histograms_text(&recording(), None, 0.5);
        assert!(text.contains("--flip 0.5"), "{text}");
        let flipped = counts(&text);
        assert_eq!((&flipped[0], &flipped[14]), (&pairs(&[("6", "5")])[0], &pairs(&[("4", "5")])[0]), "{text}");
    }

    #[test]
    fn bins_cover_the_range_hand_case() {
        let grid = Bins::over([-1.0f32, 0.0, 1.0].into_iter(), 4);
        assert_eq!((grid.min, grid.width), (-1.0, 0.5));
        assert_eq!([-1.0, -0.51, -0.5, 0.0, 0.49, 0.5, 1.0].map(|l| grid.of(l)), [0, 0, 1, 2, 2, 3, 3]);
    }
}
