//! The TensorBoard log a run leaves in `RUN/tb/`, read back as TensorBoard's loader does: every
//! record's two checksums, the version event first, then per epoch the scalars `log.csv` holds
//! and, for a method with a decoder, the reconstructions as a PNG.

use std::path::Path;

use autojoin::tensorboard::{Datum, Event, FILE_VERSION, What, masked_crc};
use prost::Message;

use crate::fixtures::{autojoin_pilotnet, resnet50};

/// Every event of every file in `run`'s board, the files in name order (as TensorBoard reads
/// them), each file's records checked whole.
pub fn events(run: &Path) -> Vec<Event> {
    let mut files: Vec<_> = std::fs::read_dir(run.join("tb")).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    let mut all = Vec::new();
    for file in files {
        let bytes = std::fs::read(&file).unwrap();
        let mut at = 0;
        let mut first = true;
        while at < bytes.len() {
            let word = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap());
            let length = &bytes[at..at + 8];
            assert_eq!(word(at + 8), masked_crc(length), "{}: length checksum at byte {at}", file.display());
            let n = u64::from_le_bytes(length.try_into().unwrap()) as usize;
            let payload = &bytes[at + 12..at + 12 + n];
            assert_eq!(word(at + 12 + n), masked_crc(payload), "{}: payload checksum at byte {at}", file.display());
            let event = Event::decode(payload).unwrap();
            if first {
                assert_eq!(event.what, Some(What::FileVersion(FILE_VERSION.to_string())), "{}", file.display());
                first = false;
            } else {
                all.push(event);
            }
            at += 16 + n;
        }
    }
    all
}

/// `(step, value)` of each scalar called `tag`, in file order.
pub fn scalars(run: &Path, tag: &str) -> Vec<(i64, f32)> {
    let mut found = Vec::new();
    for event in events(run) {
        let Some(What::Summary(summary)) = &event.what else { continue };
        for value in summary.value.iter().filter(|v| v.tag == tag) {
            if let Some(Datum::SimpleValue(v)) = value.datum {
                found.push((event.step, v));
            }
        }
    }
    found
}

/// The board against `log.csv`, column by column (6 decimals there).
fn board_matches_log(run: &Path) {
    let log = std::fs::read_to_string(run.join("log.csv")).unwrap();
    let header: Vec<&str> = log.lines().next().unwrap().split(',').collect();
    let rows: Vec<Vec<f32>> =
        log.lines().skip(1).map(|l| l.split(',').map(|c| c.parse().unwrap_or(f32::NAN)).collect()).collect();
    let tag = |column: &str| match column {
        "train_total" => "train/total".to_string(),
        "validation_loss" => "validation/loss".to_string(),
        "c" => "curriculum/c".to_string(),
        loss => format!("train/{}", loss.strip_prefix("train_").unwrap()),
    };
    for (i, column) in
        header.iter().enumerate().filter(|(_, c)| c.starts_with("train_") || ["validation_loss", "c"].contains(c))
    {
        let logged: Vec<(i64, f32)> = rows.iter().enumerate().map(|(epoch, r)| (epoch as i64, r[i])).collect();
        let board = scalars(run, &tag(column));
        assert_eq!(board.len(), logged.len(), "{}: {column}", run.display());
        for ((step, value), (epoch, expected)) in board.iter().zip(&logged) {
            assert_eq!(step, epoch);
            assert!(
                (value - expected).abs() <= 1e-5 * expected.abs().max(1.0),
                "{column} at {step}: {value} vs {expected}"
            );
        }
    }
    assert_eq!(scalars(run, "speed/images_per_s").len(), rows.len());
}

fn reconstructions(run: &Path) -> Vec<image::RgbImage> {
    let mut found = Vec::new();
    for event in events(run) {
        let Some(What::Summary(summary)) = &event.what else { continue };
        for value in &summary.value {
            if let Some(Datum::Image(picture)) = &value.datum {
                assert_eq!(value.tag, "reconstructions");
                let decoded = image::load_from_memory(&picture.encoded_image_string).unwrap().to_rgb8();
                assert_eq!((decoded.width() as i32, decoded.height() as i32), (picture.width, picture.height));
                found.push(decoded);
            }
        }
    }
    found
}

/// AutoJoin (batch 4): every loss, and per epoch the 4 frames in three columns (input,
/// reconstruction, clean); the clean column is the frames themselves, not a blank.
#[test]
fn autojoin_logs_its_losses_and_reconstructions() {
    let run = autojoin_pilotnet();
    board_matches_log(run);
    let pictures = reconstructions(run);
    assert_eq!(pictures.len(), 1, "one epoch, one picture");
    let (w, h) = (autojoin::frame::WIDTH as u32, autojoin::frame::HEIGHT as u32);
    assert_eq!(pictures[0].width(), 3 * w);
    assert!(pictures[0].height() > 4 * h && pictures[0].height() < 4 * h + 20, "{}", pictures[0].height());
    let clean_column: Vec<u8> =
        pictures[0].enumerate_pixels().filter(|(x, y, _)| *x >= 2 * w && *y > 20).flat_map(|(_, _, p)| p.0).collect();
    let spread = clean_column.iter().max().unwrap() - clean_column.iter().min().unwrap();
    assert!(spread > 100, "the clean frames are pictures (values spread {spread})");
}

/// Standard on ResNet-50: its one loss, and no decoder so no pictures.
#[test]
fn standard_logs_its_loss_and_no_pictures() {
    let run = resnet50();
    board_matches_log(run);
    assert_eq!(scalars(run, "train/regression").len(), 1);
    assert!(reconstructions(run).is_empty());
}
