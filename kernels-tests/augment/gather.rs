use autojoin::data::resident::Resident;
use autojoin::data::{self, Source};
use autojoin::ops::augment::gather::{Chunk, Gather};
use autojoin::ops::augment::perturb::image_words;
use autojoin::ops::{Backend, DType, View};
use rand::{Rng, SeedableRng};

use crate::harness::{backends, describe_seed, gpu, native, seed};

/// A batch spanning several chunks (the chunk limit forced down to 3 images) gathers the same
/// words on the GPU and the native backend as on the CPU, and the right images, mirrored where
/// asked.
#[test]
fn chunked_gather_matches_cpu() {
    let (set, _) =
        data::load(&Source::Synthetic { count: 11, seed: 4 }, &autojoin::data::LoadOptions::default()).unwrap();
    let words = image_words(autojoin::frame::HEIGHT, autojoin::frame::WIDTH);
    let indices: Vec<u32> = vec![10, 0, 3, 3, 7, 1, 9];
    let mirrored: Vec<u32> = vec![0, 1, 0, 1, 1, 0, 0];
    let mut results = Vec::new();
    for mut backend in [Backend::cpu(), Backend::gpu(gpu()).unwrap(), native()] {
        let resident = Resident::upload(&mut backend, &set, Some(3 * words as u64 * 4)).unwrap();
        assert_eq!(resident.chunks.len(), 4);
        let idx = backend.alloc(indices.len(), DType::U32, "indices").unwrap();
        let flags = backend.alloc(indices.len(), DType::U32, "mirrored").unwrap();
        let out = backend.alloc(indices.len() * words, DType::U32, "batch").unwrap();
        backend.write_u32(idx, 0, &indices).unwrap();
        backend.write_u32(flags, 0, &mirrored).unwrap();
        backend.write_u32(out, 0, &vec![0xdead_beef; indices.len() * words]).unwrap();
        let gather = resident.gather(View::whole(idx), View::whole(flags), View::whole(out), indices.len());
        backend.execute(&[gather.op()]).unwrap();
        results.push(backend.read_u32(out).unwrap());
    }
    assert_eq!(results[0], results[1], "gpu");
    assert_eq!(results[0], results[2], "native");
    let (w, len) = (autojoin::frame::WIDTH, autojoin::frame::LEN);
    for (b, &i) in indices.iter().enumerate() {
        let bytes: Vec<u8> = results[1][b * words..(b + 1) * words].iter().flat_map(|w| w.to_le_bytes()).collect();
        let image = set.image(i as usize);
        if mirrored[b] == 0 {
            assert_eq!(&bytes[..len], image, "batch position {b}");
        } else {
            // Row 40, column 13 shows column 200 - 1 - 13 of the same row, each channel its own.
            for c in 0..3 {
                assert_eq!(bytes[(40 * w + 13) * 3 + c], image[(40 * w + w - 1 - 13) * 3 + c], "position {b}");
            }
            assert_ne!(&bytes[..len], image, "position {b} was not mirrored");
        }
    }
}

/// Tiny frames by hand: a 3 x 2 RGB image (18 bytes, 5 words with 2 bytes of padding) whose
/// mirror swaps its first and last columns and keeps its middle one.
#[test]
fn a_mirrored_frame_by_hand() {
    let image: Vec<u8> = (1..=18).collect(); // row 0: pixels (1,2,3) (4,5,6) (7,8,9); row 1: 10..18
    let mirrored: Vec<u8> = vec![7, 8, 9, 4, 5, 6, 1, 2, 3, 16, 17, 18, 13, 14, 15, 10, 11, 12];
    for mut backend in backends() {
        let words = gather_on(&mut backend, &pack(&image), 1, 5, 3, 18, &[0, 0], &[1, 0]);
        assert_eq!(&words[..5], &pack(&mirrored)[..], "mirrored on {}", backend.name());
        assert_eq!(&words[5..], &pack(&image)[..], "unmirrored on {}", backend.name());
    }
}

/// Seeded random frames of odd sizes (an odd width, a last word padded) in two chunks: every
/// backend gathers and mirrors the same words, and a poisoned output shows any word left out.
#[test]
fn odd_sized_mirrored_gathers_agree() {
    for case in 0..4u64 {
        let seed = seed(0x6a7 + case);
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let (width, height) = (rng.random_range(1..23usize), rng.random_range(1..9usize));
        let bytes = width * height * 3;
        let words = bytes.div_ceil(4);
        let images = rng.random_range(2..9usize);
        // Random bytes, each image's last word padded with zeros as the packer leaves it.
        let data: Vec<u32> = (0..images)
            .flat_map(|_| {
                let image: Vec<u8> = (0..bytes).map(|_| rng.random()).collect();
                pack(&image)
            })
            .collect();
        let batch = rng.random_range(1..7usize);
        let indices: Vec<u32> = (0..batch).map(|_| rng.random_range(0..images as u32)).collect();
        let flags: Vec<u32> = (0..batch).map(|_| rng.random_range(0..2)).collect();
        let mut results = Vec::new();
        for mut backend in backends() {
            results.push(gather_on(&mut backend, &data, images, words, width, bytes, &indices, &flags));
        }
        let what = format!("{width} x {height}, batch {batch} ({})", describe_seed(seed));
        assert!(!results[1].contains(&0xdead_beef), "a word left unwritten, {what}");
        assert_eq!(results[0], results[1], "gpu, {what}");
        assert_eq!(results[0], results[2], "native, {what}");
    }
}

/// Bytes packed four to a little-endian word, the last one padded with zeros.
fn pack(bytes: &[u8]) -> Vec<u32> {
    bytes.chunks(4).map(|c| c.iter().enumerate().fold(0u32, |w, (k, &v)| w | (v as u32) << (8 * k))).collect()
}

/// The words of a gather of `indices` from `images` packed images of `words` words (split in
/// two chunks), mirrored by `flags`, into a poisoned output.
#[allow(clippy::too_many_arguments)]
fn gather_on(
    backend: &mut Backend,
    data: &[u32],
    images: usize,
    words: usize,
    width: usize,
    bytes: usize,
    indices: &[u32],
    flags: &[u32],
) -> Vec<u32> {
    let split = images.div_ceil(2);
    let mut chunks = Vec::new();
    for (first, n) in [(0, split), (split, images - split)] {
        if n > 0 {
            let buf = backend.alloc(n * words, DType::U32, "chunk").unwrap();
            backend.write_u32(buf, 0, &data[first * words..(first + n) * words]).unwrap();
            chunks.push(Chunk { buf, first, images: n });
        }
    }
    let batch = indices.len();
    let idx = backend.alloc(batch, DType::U32, "indices").unwrap();
    let f = backend.alloc(batch, DType::U32, "mirrored").unwrap();
    let out = backend.alloc(batch * words, DType::U32, "batch").unwrap();
    backend.write_u32(idx, 0, indices).unwrap();
    backend.write_u32(f, 0, flags).unwrap();
    backend.write_u32(out, 0, &vec![0xdead_beef; batch * words]).unwrap();
    let gather = Gather {
        chunks,
        image_words: words,
        image_bytes: bytes,
        width,
        indices: View::whole(idx),
        mirrored: View::whole(f),
        out: View::whole(out),
        batch,
    };
    backend.execute(&[gather.op()]).unwrap();
    backend.read_u32(out).unwrap()
}
