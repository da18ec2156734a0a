//! TensorBoard's event files, as its own loader reads them: a TFRecord stream (each record its
//! length, the length's masked CRC-32C, the bytes, their masked CRC-32C) of `Event` protobufs
//! (field numbers from TensorFlow's `event.proto` and `summary.proto`) holding scalars and PNG
//! images. No knowledge of training: `train` says what to write.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use prost::Message;

use crate::error::{Error, Result};

#[derive(Clone, PartialEq, Message)]
pub struct Event {
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    #[prost(int64, tag = "2")]
    pub step: i64,
    #[prost(oneof = "What", tags = "3, 5")]
    pub what: Option<What>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
pub enum What {
    /// The first event of every file: the format's version.
    #[prost(string, tag = "3")]
    FileVersion(String),
    #[prost(message, tag = "5")]
    Summary(Summary),
}

#[derive(Clone, PartialEq, Message)]
pub struct Summary {
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<Value>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Value {
    #[prost(string, tag = "1")]
    pub tag: String,
    #[prost(oneof = "Datum", tags = "2, 4")]
    pub datum: Option<Datum>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
pub enum Datum {
    #[prost(float, tag = "2")]
    SimpleValue(f32),
    #[prost(message, tag = "4")]
    Image(ImageSummary),
}

#[derive(Clone, PartialEq, Message)]
pub struct ImageSummary {
    #[prost(int32, tag = "1")]
    pub height: i32,
    #[prost(int32, tag = "2")]
    pub width: i32,
    /// 3: RGB.
    #[prost(int32, tag = "3")]
    pub colorspace: i32,
    /// The PNG file's bytes.
    #[prost(bytes = "vec", tag = "4")]
    pub encoded_image_string: Vec<u8>,
}

/// The version string TensorBoard expects in a file's first event.
pub const FILE_VERSION: &str = "brain.Event:2";
const RGB: i32 = 3;

/// TFRecord's checksum: CRC-32C, rotated right by 15 bits and offset, so that a record holding
/// checksums does not checksum to a simple value.
pub fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One TFRecord: the payload's length (u64, little-endian), its masked CRC, the payload, its
/// masked CRC.
pub fn record(payload: &[u8]) -> Vec<u8> {
    let length = (payload.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(payload.len() + 16);
    out.extend_from_slice(&length);
    out.extend_from_slice(&masked_crc(&length).to_le_bytes());
    out.extend_from_slice(payload);
    out.extend_from_slice(&masked_crc(payload).to_le_bytes());
    out
}

/// A scalar's `Value`.
pub fn scalar(tag: &str, value: f32) -> Value {
    Value { tag: tag.to_string(), datum: Some(Datum::SimpleValue(value)) }
}

/// An image's `Value` (HWC RGB pixels, stored as PNG).
pub fn image(tag: &str, width: usize, height: usize, rgb: &[u8]) -> Result<Value> {
    let png = crate::plot::encode(Path::new("image.png"), width, height, rgb)?;
    let image = ImageSummary { height: height as i32, width: width as i32, colorspace: RGB, encoded_image_string: png };
    Ok(Value { tag: tag.to_string(), datum: Some(Datum::Image(image)) })
}

/// One event file that grows by whole records, each flushed to the disk as it is written, so a
/// crash loses at most the record being written (which TensorBoard's loader skips).
pub struct EventWriter {
    file: File,
    path: PathBuf,
}

/// Whether a file name is one of the event files [`EventWriter`] writes (another program's in the
/// same folder are not).
pub fn is_ours(name: &str) -> bool {
    name.strip_prefix("events.out.tfevents.").is_some_and(|rest| rest.contains(".autojoin."))
}

impl EventWriter {
    /// A new file in `dir` (made if missing), named as TensorBoard looks for them
    /// (`events.out.tfevents.SECONDS.HOST`, here `autojoin.PID`, and `.K` after it for the K-th
    /// further file one process starts in the same second: two trainings of one program can),
    /// starting with its version. TensorBoard reads the files in name order, so the later sorts
    /// after the earlier.
    pub fn create(dir: &Path) -> Result<EventWriter> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let seconds = now().floor() as u64;
        let base = format!("events.out.tfevents.{seconds}.autojoin.{}", std::process::id());
        let mut again = 0;
        let (file, path) = loop {
            let path = dir.join(if again == 0 { base.clone() } else { format!("{base}.{again}") });
            match File::options().create_new(true).append(true).open(&path) {
                Ok(file) => {
                    crate::fsutil::point("created an event file");
                    break (file, path);
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => again += 1,
                Err(e) => return Err(Error::io(&path, e)),
            }
        };
        let mut writer = EventWriter { file, path };
        writer.write(0, What::FileVersion(FILE_VERSION.to_string()))?;
        Ok(writer)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Values at `step`, as one summary.
    pub fn summary(&mut self, step: i64, value: Vec<Value>) -> Result<()> {
        self.write(step, What::Summary(Summary { value }))
    }

    fn write(&mut self, step: i64, what: What) -> Result<()> {
        let event = Event { wall_time: now(), step, what: Some(what) };
        let written = self.file.write_all(&record(&event.encode_to_vec())).and_then(|_| self.file.sync_data());
        written.map_err(|e| Error::io(&self.path, e))?;
        crate::fsutil::point("appended an event");
        Ok(())
    }
}

fn now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// CRC-32C's published check value, and TFRecord's mask worked by hand from it:
    /// 0xE3069283 rotated right by 15 is 0x2507C60D; plus 0xA282EAD8 is 0xC78AB0E5.
    #[test]
    fn the_checksum_is_castagnoli_masked_as_tfrecord_does() {
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(masked_crc(b"123456789"), 0xC78A_B0E5);
    }

    /// A scalar event's bytes, written out field by field from the protobuf encoding rules.
    #[test]
    fn a_scalar_event_encodes_as_the_protobuf_rules_say() {
        let event =
            Event { wall_time: 1.5, step: 3, what: Some(What::Summary(Summary { value: vec![scalar("loss", 0.25)] })) };
        let mut expected = vec![0x09]; // field 1, 64-bit
        expected.extend_from_slice(&1.5f64.to_le_bytes());
        expected.extend_from_slice(&[0x10, 0x03]); // field 2, varint 3
        // field 5, length 13: Summary { field 1, length 11: Value { field 1: "loss", field 2: 0.25 } }
        expected.extend_from_slice(&[0x2a, 13, 0x0a, 11, 0x0a, 4]);
        expected.extend_from_slice(b"loss");
        expected.push(0x15); // field 2, 32-bit
        expected.extend_from_slice(&0.25f32.to_le_bytes());
        assert_eq!(event.encode_to_vec(), expected);
    }

    #[test]
    fn a_record_frames_its_payload_with_both_checksums() {
        let framed = record(b"abc");
        assert_eq!(framed.len(), 3 + 16);
        assert_eq!(&framed[..8], &3u64.to_le_bytes());
        assert_eq!(&framed[8..12], &masked_crc(&3u64.to_le_bytes()).to_le_bytes());
        assert_eq!(&framed[12..15], b"abc");
        assert_eq!(&framed[15..], &masked_crc(b"abc").to_le_bytes());
    }

    /// Two files one process starts in one second (two trainings of one program, as the native
    /// backend runs a short one in under a second) get two names, the later sorting after.
    #[test]
    fn two_writers_in_one_second_write_two_files_in_order() {
        let dir = std::env::temp_dir().join(format!("autojoin-tb-names-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let writers: Vec<EventWriter> = (0..3).map(|_| EventWriter::create(&dir).unwrap()).collect();
        let names: Vec<String> =
            writers.iter().map(|w| w.path().file_name().unwrap().to_string_lossy().into_owned()).collect();
        let mut sorted = names.clone();
        sorted.sort();
        assert_eq!(sorted, names, "created in name order");
        assert!(names.windows(2).all(|w| w[0] != w[1]), "{names:?}");
        assert!(names.iter().all(|n| n.starts_with("events.out.tfevents.")), "{names:?}");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
