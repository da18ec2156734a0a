//! Train, validation and test splits: the source's own where it gives one, else contiguous
//! blocks of a recorded drive (neighbouring frames are near-identical, so a random split would
//! leak training frames into the test set) or frames at random (the synthetic set).

use super::{Dataset, Role, authors};
use crate::error::{Error, Result};

/// How frames are split (`--split`). A recorded drive has near-identical neighbouring frames, so
/// a random split leaks the training set into the test set; contiguous blocks do not.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SplitMode {
    /// The source's own split where it has one; else blocks for a SullyChen folder or CSV index,
    /// random for the synthetic set (independent frames).
    Auto,
    /// Contiguous blocks of up to `SPLIT_BLOCK` frames, whole blocks to each split.
    Blocks,
    /// Frames at random (how runs split before `--split` existed).
    Random,
    /// The source's own (the authors' `labels_train.csv`/`labels_test.csv`, or a CSV index's
    /// `split` column); validation is 10% of the given training frames, at random, unless the
    /// source names validation frames too. What `auto` uses when a source gives one.
    Given,
}

crate::named::impl_named!(SplitMode {
    Auto = "auto": "the source's own split where it has one; else blocks for a folder or CSV index, random for the synthetic set",
    Blocks = "blocks": "contiguous blocks of frames, whole blocks to each split",
    Random = "random": "frames at random (how runs split before --split existed)",
    Given = "given": "the source's own (the authors' label files, or a CSV index's split column)",
});

/// Frames per block of a block split (5 s of SullyChen's 20 fps); fewer on a small source, so
/// that it has at least 20 blocks.
pub const SPLIT_BLOCK: usize = 100;

impl SplitMode {
    /// The mode `Auto` stands for on the source `data` (as `--data` names it), `given` when the
    /// source splits its frames itself.
    pub fn resolve(self, data: &str, given: bool) -> SplitMode {
        match self {
            SplitMode::Auto if given => SplitMode::Given,
            SplitMode::Auto if data.starts_with("synthetic") => SplitMode::Random,
            SplitMode::Auto => SplitMode::Blocks,
            other => other,
        }
    }
}

/// Indices of the train, validation and test splits, deterministic from `seed`: the test split
/// is 20% of the source, the validation split 10% of the rest (docs/method.md).
#[derive(Clone, Debug, PartialEq)]
pub struct Splits {
    pub train: Vec<usize>,
    pub validation: Vec<usize>,
    pub test: Vec<usize>,
}

impl Splits {
    /// A random split of `len` frames.
    pub fn new(len: usize, seed: u64) -> Splits {
        Splits::of_units(&(0..len).map(|i| i..i + 1).collect::<Vec<_>>(), seed)
    }

    /// The split `mode` (resolved for the source `data`) of `len` frames that carry no split
    /// of their own.
    pub fn with_mode(len: usize, seed: u64, mode: SplitMode, data: &str) -> Splits {
        match mode.resolve(data, false) {
            SplitMode::Blocks => {
                let block = SPLIT_BLOCK.min((len / 20).max(1));
                Splits::of_units(&(0..len).step_by(block).map(|s| s..(s + block).min(len)).collect::<Vec<_>>(), seed)
            }
            _ => Splits::new(len, seed),
        }
    }

    /// The split `mode` of `frames`, loaded from the source `data`: its own split where it has
    /// one and the mode allows (`auto` or `given`). Frames of several cameras split by their
    /// recorded row, so that a moment of the drive is in one split, and a side camera's image
    /// (its label moved by an offset, a training device) only ever trains.
    pub fn of(frames: &Dataset, seed: u64, mode: SplitMode, data: &str) -> Result<Splits> {
        if let (Some(views), None) = (&frames.views, &frames.roles) {
            let mut rows: Vec<usize> = views.iter().map(|v| v.row).collect();
            rows.dedup();
            let by_row = Splits::with_mode(rows.len(), seed, mode, data);
            let mut split_of = std::collections::HashMap::new();
            for (k, part) in [&by_row.train, &by_row.validation, &by_row.test].into_iter().enumerate() {
                split_of.extend(part.iter().map(|&r| (rows[r], k)));
            }
            let mut out = Splits { train: Vec::new(), validation: Vec::new(), test: Vec::new() };
            for (i, v) in views.iter().enumerate() {
                match (split_of[&v.row], v.side) {
                    (0, _) => out.train.push(i),
                    (1, false) => out.validation.push(i),
                    (2, false) => out.test.push(i),
                    _ => {}
                }
            }
            return Ok(out);
        }
        let Some(roles) = &frames.roles else {
            if mode == SplitMode::Given {
                return Err(Error::setting(
                    "--split",
                    format!(
                        "--split given: {data} has no split of its own (a folder with {} and {}, or a CSV \
                     index with a split column)",
                        authors::TRAIN,
                        authors::TEST
                    ),
                ));
            }
            return Ok(Splits::with_mode(frames.len(), seed, mode, data));
        };
        if mode.resolve(data, true) != SplitMode::Given {
            return Ok(Splits::with_mode(frames.len(), seed, mode, data));
        }
        let with = |role: Role| (0..roles.len()).filter(|&i| roles[i] == role).collect::<Vec<usize>>();
        let (mut train, mut validation, test) = (with(Role::Train), with(Role::Validation), with(Role::Test));
        if validation.is_empty() {
            // 10% of the training frames at random (as the authors' train_test_split).
            use rand::SeedableRng;
            use rand::seq::SliceRandom;
            let count = (train.len() / 10).max((train.len() > 2) as usize);
            let mut order = train.clone();
            order.shuffle(&mut rand::rngs::StdRng::seed_from_u64(seed ^ 0x7a11_da7e));
            validation = order[..count].to_vec();
            validation.sort_unstable();
            train.retain(|i| validation.binary_search(i).is_err());
        }
        if train.is_empty() || test.is_empty() {
            return Err(Error::data(
                data,
                None,
                format!(
                    "{data}: its own split gives {} training and {} test frames; both need some",
                    train.len(),
                    test.len()
                ),
            ));
        }
        Ok(Splits { train, validation, test })
    }

    /// Whole units (ranges of frames) shuffled by `seed`, then dealt out: 20% of them to test,
    /// 10% of the rest to validation (at least one each when there are three or more).
    fn of_units(units: &[std::ops::Range<usize>], seed: u64) -> Splits {
        use rand::SeedableRng;
        use rand::seq::SliceRandom;
        let n = units.len();
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut rand::rngs::StdRng::seed_from_u64(seed ^ 0x0051_7175));
        let test_len = (n / 5).max((n > 2) as usize);
        let rest = n - test_len;
        let validation_len = (rest / 10).max((rest > 2) as usize);
        let frames = |picked: &[usize]| {
            let mut v: Vec<usize> = picked.iter().flat_map(|&u| units[u].clone()).collect();
            v.sort_unstable();
            v
        };
        Splits {
            test: frames(&order[..test_len]),
            validation: frames(&order[test_len..test_len + validation_len]),
            train: frames(&order[test_len + validation_len..]),
        }
    }
}
