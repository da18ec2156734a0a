//! A data set uploaded once to the backend as packed u8, split into chunks that each fit one
//! storage binding, and gathered into batches by index with [`Gather`].

use super::Dataset;
use crate::error::{Error, Result};
use crate::frame::{HEIGHT, WIDTH};
use crate::ops::augment::gather::{Chunk, Gather};
use crate::ops::augment::perturb::{image_words, pack_images};
use crate::ops::{Backend, DType, View};

pub struct Resident {
    pub chunks: Vec<Chunk>,
    pub image_words: usize,
    pub len: usize,
}

impl Resident {
    /// Upload `data`. Chunks hold at most `max_chunk_bytes` (default: the adapter's largest
    /// storage binding and buffer, 128 MiB on lavapipe).
    pub fn upload(backend: &mut Backend, data: &Dataset, max_chunk_bytes: Option<u64>) -> Result<Resident> {
        let words = image_words(HEIGHT, WIDTH);
        let limit = max_chunk_bytes.unwrap_or(match backend {
            Backend::Gpu(m) => m.gpu.limits().max_storage_buffer_binding_size.min(m.gpu.limits().max_buffer_size),
            Backend::Cpu(_) => u64::MAX,
        });
        let per_chunk = (limit / (words as u64 * 4)).min(data.len() as u64) as usize;
        if per_chunk == 0 {
            return Err(Error::invalid(format!("a chunk of {limit} bytes cannot hold one image")));
        }
        let mut chunks = Vec::new();
        for first in (0..data.len()).step_by(per_chunk) {
            let images = per_chunk.min(data.len() - first);
            let buf = backend.alloc(images * words, DType::U32, "data set chunk")?;
            let frames: Vec<&[u8]> = (first..first + images).map(|i| data.image(i)).collect();
            backend.write_u32(buf, 0, &pack_images(&frames))?;
            chunks.push(Chunk { buf, first, images });
        }
        Ok(Resident { chunks, image_words: words, len: data.len() })
    }

    /// Gather `batch` frames by `indices` into `out`, each mirrored where `mirrored` says.
    pub fn gather(&self, indices: View, mirrored: View, out: View, batch: usize) -> Gather {
        Gather {
            chunks: self.chunks.clone(),
            image_words: self.image_words,
            image_bytes: crate::frame::LEN,
            width: WIDTH,
            indices,
            mirrored,
            out,
            batch,
        }
    }
}
