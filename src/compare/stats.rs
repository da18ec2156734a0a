//! What a comparison over seeds and frames can say: a method's mean over its seeds with the
//! standard error of that mean, and the paired difference of two methods on the same test
//! frames (each frame's share of MA, averaged over a category's cases and the seeds both ran).

use crate::metrics::frame_ma;

/// A mean over `n` values and its standard error (the sample deviation over sqrt n; None for
/// a single value, which says nothing of the spread).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    pub mean: f64,
    pub se: Option<f64>,
    pub n: usize,
}

impl Estimate {
    /// None for no values.
    pub fn of(values: &[f64]) -> Option<Estimate> {
        let n = values.len();
        if n == 0 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let se = (n > 1).then(|| {
            let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
            (var / n as f64).sqrt()
        });
        Some(Estimate { mean, se, n })
    }

    /// `12.34` or `12.34 ± 0.56`, with `digits` decimals (the error with the same).
    pub fn text(&self, digits: usize) -> String {
        match self.se {
            Some(se) => format!("{:.digits$} ± {se:.digits$}", self.mean),
            None => format!("{:.digits$}", self.mean),
        }
    }
}

/// How much better one method's MA is than another's on the same frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Paired {
    /// The difference of their MA (points): the mean over frames of each frame's difference.
    pub diff: f64,
    /// Its standard error over the frames.
    pub se: f64,
    pub frames: usize,
    /// Seeds both methods ran (each frame's difference is averaged over them).
    pub seeds: usize,
}

/// A difference the frames resolve: at least twice its standard error (about 95% two-sided).
pub const RESOLVED_Z: f64 = 2.0;

impl Paired {
    /// `a` against `b`: each is, per seed both ran, the category's cases, each the errors e of
    /// the same test frames in the same order. None when they share no seed, a case or frame
    /// count differs, or there are fewer than two frames.
    pub fn of(a: &[Vec<&[f32]>], b: &[Vec<&[f32]>]) -> Option<Paired> {
        let frames = a.first()?.first()?.len();
        let same_shape = |runs: &[Vec<&[f32]>]| {
            runs.iter().all(|cases| cases.len() == a[0].len() && cases.iter().all(|e| e.len() == frames))
        };
        if a.len() != b.len() || !same_shape(a) || !same_shape(b) || frames < 2 {
            return None;
        }
        let per_frame: Vec<f64> = (0..frames)
            .map(|i| {
                let mut sum = 0.0;
                for (ca, cb) in a.iter().zip(b) {
                    for (ea, eb) in ca.iter().zip(cb) {
                        sum += frame_ma(ea[i] as f64) - frame_ma(eb[i] as f64);
                    }
                }
                sum / (a.len() * a[0].len()) as f64
            })
            .collect();
        let e = Estimate::of(&per_frame)?;
        Some(Paired { diff: e.mean, se: e.se?, frames, seeds: a.len() })
    }

    /// Whether the frames resolve it (|diff| >= 2 se; a difference of 0 with no spread never).
    pub fn resolved(&self) -> bool {
        self.diff != 0.0 && self.diff.abs() >= RESOLVED_Z * self.se
    }

    /// `+1.23 ± 0.45*` (the star where resolved).
    pub fn text(&self) -> String {
        format!("{:+.2} ± {:.2}{}", self.diff, self.se, if self.resolved() { "*" } else { "" })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_estimate_by_hand() {
        // 1, 2, 3, 6: mean 3, sample variance (4 + 1 + 0 + 9) / 3 = 14/3, se sqrt(14/12).
        let e = Estimate::of(&[1.0, 2.0, 3.0, 6.0]).unwrap();
        assert_eq!(e.mean, 3.0);
        assert!((e.se.unwrap() - (14.0f64 / 12.0).sqrt()).abs() < 1e-12);
        assert_eq!(e.text(1), "3.0 ± 1.1");
        assert_eq!(Estimate::of(&[2.5]).unwrap().text(2), "2.50");
        assert_eq!(Estimate::of(&[]), None);
    }

    /// Two frames, one case, one seed: frame 0's errors 1 and 10 (within 6 and 3 of the six
    /// thresholds: frame MA 100 and 50), frame 1's 40 and 40 (1 of 6 each). The
    /// differences are 50 and 0: mean 25, sample sd sqrt(1250), se 25.
    #[test]
    fn a_paired_difference_by_hand() {
        let a: [&[f32]; 1] = [&[1.0, 40.0]];
        let b: [&[f32]; 1] = [&[10.0, 40.0]];
        let p = Paired::of(&[a.to_vec()], &[b.to_vec()]).unwrap();
        assert!((p.diff - 25.0).abs() < 1e-9 && (p.se - 25.0).abs() < 1e-9, "{p:?}");
        assert!(!p.resolved(), "one standard error is not a resolved difference");
        assert_eq!(p.text(), "+25.00 ± 25.00");
        // The same frames twice over (two seeds alike): the difference stands, the frames too.
        let twice = Paired::of(&[a.to_vec(), a.to_vec()], &[b.to_vec(), b.to_vec()]).unwrap();
        assert_eq!((twice.diff, twice.se, twice.seeds), (p.diff, p.se, 2));
        // Other frame counts or case counts do not pair.
        let short: [&[f32]; 1] = [&[1.0]];
        assert_eq!(Paired::of(&[a.to_vec()], &[short.to_vec()]), None);
        assert_eq!(Paired::of(&[a.to_vec()], &[]), None);
        // Many frames all better by one threshold (e 1 against 2: 6 of 6 against 5 of 6) resolve.
        let many_a = vec![1.0f32; 50];
        let mut many_b = vec![2.0f32; 50];
        many_b[0] = 1.0;
        let p = Paired::of(&[vec![many_a.as_slice()]], &[vec![many_b.as_slice()]]).unwrap();
        assert!(p.resolved() && p.diff > 0.0, "{p:?}");
    }
}
