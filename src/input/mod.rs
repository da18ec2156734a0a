//! The input stage of every step (training, evaluation, benchmarks), on the GPU: gather the
//! batch from the resident data set by index (each frame mirrored where the step says), draw each image's perturbation (the AutoJoin
//! schedule) or use fixed specs, perturb, and write the network input, the clean reconstruction
//! target and the labels. Per step the host writes only the batch indices, their labels and the
//! schedule words.

use crate::data::Dataset;
use crate::data::resident::Resident;
use crate::error::Result;
use crate::models::Session;
use crate::ops::augment::perturb::{Perturb, ScheduleSpecs};
use crate::ops::augment::unseen::Corrupt;
use crate::ops::{BufId, DType, Op, View};
use crate::perturb::unseen::{Corruption, Tables, UNSEEN_SPEC_WORDS, UnseenSpec, fog_maps, frost::Textures};
use crate::perturb::{Draw, SCHEDULE_WORDS, SPEC_WORDS, Spec};

pub struct InputStage {
    pub resident: Resident,
    pub labels: Vec<f32>,
    /// Each frame's throttle, where the data records one.
    pub throttle: Option<Vec<f32>>,
    /// Each frame's speed over [`crate::models::SPEED_SCALE`], where the network takes it.
    speed: Option<Vec<f32>>,
    pub batch: usize,
    indices: BufId,
    /// Per batch position, 1 where the frame is mirrored left-right (`--flip`).
    mirrored: BufId,
    packed: BufId,
    /// Specs drawn on the GPU by the schedule (training).
    drawn: BufId,
    /// Specs written by the host (clean validation, evaluation cases).
    fixed: BufId,
    schedule: BufId,
}

impl InputStage {
    /// Upload `data` to the session's backend and allocate the buffers of a batch of `batch`
    /// images (the network's batch, or a fraction of it when a recipe feeds each image several
    /// times: AugMix's network sees the clean image and two mixed ones).
    pub fn new(session: &mut Session, data: &Dataset, batch: usize) -> Result<InputStage> {
        if batch == 0 || !session.batch().is_multiple_of(batch) {
            return Err(crate::Error::invalid(format!(
                "an input batch of {batch} does not divide the network's batch of {}",
                session.batch()
            )));
        }
        // A network that takes the speed is fed the recorded one; frames without are refused.
        let speed = match (session.net.speed, &data.speed) {
            (None, _) => None,
            (Some(_), Some(s)) => Some(s.iter().map(|v| v / crate::models::SPEED_SCALE).collect()),
            (Some(_), None) => {
                return Err(crate::Error::setting(
                    "--data",
                    "the model takes the car's speed as an input (train --speed-input), and these frames record \
                     none (a Udacity log's speed column does)",
                ));
            }
        };
        let backend = &mut session.backend;
        let resident = Resident::upload(backend, data, None)?;
        let words = resident.image_words;
        let stage = InputStage {
            indices: backend.alloc(batch, DType::U32, "batch indices")?,
            mirrored: backend.alloc(batch, DType::U32, "mirrored frames")?,
            packed: backend.alloc(batch * words, DType::U32, "batch images")?,
            drawn: backend.alloc(batch * SPEC_WORDS, DType::U32, "scheduled specs")?,
            fixed: backend.alloc(batch * SPEC_WORDS, DType::U32, "fixed specs")?,
            schedule: backend.alloc(SCHEDULE_WORDS, DType::U32, "schedule")?,
            resident,
            labels: data.labels.clone(),
            throttle: data.throttle.clone(),
            speed,
            batch,
        };
        stage.set_fixed_specs(session, &vec![Spec::IDENTITY; batch])?;
        Ok(stage)
    }

    /// Input ops: gather, (schedule,) perturb into the session's image and clean tensors.
    pub fn ops(&self, session: &Session, scheduled: bool) -> Vec<Op> {
        let mut ops = vec![self.gather_op()];
        if scheduled {
            ops.push(self.schedule_op(Draw::Schedule, View::whole(self.drawn)));
        }
        ops.push(self.perturb_op(session, View::whole(if scheduled { self.drawn } else { self.fixed })));
        ops
    }

    /// The batch's frames from the resident set, by the indices [`InputStage::set_batch`] wrote.
    pub fn gather_op(&self) -> Op {
        let (indices, mirrored) = (View::whole(self.indices), View::whole(self.mirrored));
        self.resident.gather(indices, mirrored, View::whole(self.packed), self.batch).op()
    }

    /// The gathered batch (packed u8 images).
    pub fn gathered(&self) -> View {
        View::whole(self.packed)
    }

    /// Draw the batch's specs from the step's schedule words, by `draw`.
    pub fn schedule_op(&self, draw: Draw, specs: View) -> Op {
        ScheduleSpecs { schedule: View::whole(self.schedule), specs, batch: self.batch, draw }.op()
    }

    /// The step's schedule words (what [`InputStage::set_schedule`] wrote), for ops that draw
    /// from them beside the specs (AugMix's mixing weights).
    pub fn schedule(&self) -> View {
        View::whole(self.schedule)
    }

    /// Perturb the gathered batch by `specs` into the session's image (and clean) tensors.
    pub fn perturb_op(&self, session: &Session, specs: View) -> Op {
        let net = session.net;
        Perturb {
            network: Some(session.built.value(net.image)),
            clean: net.clean.map(|c| session.built.value(c)),
            ..self.perturb(specs)
        }
        .op()
    }

    /// A perturbation of the gathered batch by `specs` with no outputs yet (a recipe picks
    /// them, or another source: a chain of ops feeds each pass's 8-bit result to the next).
    pub fn perturb(&self, specs: View) -> Perturb {
        Perturb {
            batch: self.batch,
            height: crate::frame::HEIGHT,
            width: crate::frame::WIDTH,
            specs,
            source: View::whole(self.packed),
            unpacked_source: false,
            only: None,
            network: None,
            bytes: None,
            clean: None,
        }
    }

    /// The host-written specs (the identity in training).
    pub fn fixed_specs(&self) -> View {
        View::whole(self.fixed)
    }

    /// Point the next run at these data-set indices (exactly one batch) and write their labels
    /// (repeated for every copy of the batch the network sees).
    pub fn set_batch(&self, session: &mut Session, indices: &[usize]) -> Result<()> {
        self.set_frames(session, indices, &[])
    }

    /// [`InputStage::set_batch`], with the frame at each position where `mirrored` is true
    /// mirrored left-right and its angle negated (a mirror image of the road steers the other
    /// way); an empty `mirrored` mirrors none.
    pub fn set_frames(&self, session: &mut Session, indices: &[usize], mirrored: &[bool]) -> Result<()> {
        let flags: Vec<u32> = (0..indices.len()).map(|b| u32::from(mirrored.get(b) == Some(&true))).collect();
        let idx: Vec<u32> = indices.iter().map(|&i| i as u32).collect();
        let labels: Vec<f32> =
            indices.iter().zip(&flags).map(|(&i, &m)| if m == 1 { -self.labels[i] } else { self.labels[i] }).collect();
        session.backend.write_u32(self.indices, 0, &idx)?;
        session.backend.write_u32(self.mirrored, 0, &flags)?;
        let copies = session.batch() / self.batch;
        // A mirror image steers the other way at the same throttle. Frames without a recorded
        // throttle (images to predict) give the throttle loss a target of 0, which no training
        // sees: `train` refuses such data for a throttle output before any work.
        if session.net.throttle_label.is_some() {
            let throttle: Vec<f32> = match &self.throttle {
                Some(recorded) => indices.iter().map(|&i| recorded[i]).collect(),
                None => vec![0.0; indices.len()],
            };
            session.set_throttle(&throttle.repeat(copies))?;
        }
        if let Some(speed) = &self.speed {
            let speeds: Vec<f32> = indices.iter().map(|&i| speed[i]).collect();
            session.set_speed(&speeds.repeat(copies))?;
        }
        session.set_labels(&labels.repeat(copies))
    }

    pub fn set_schedule(&self, session: &mut Session, words: &[u32]) -> Result<()> {
        session.backend.write_u32(self.schedule, 0, words)
    }

    pub fn set_fixed_specs(&self, session: &mut Session, specs: &[Spec]) -> Result<()> {
        session.backend.write_u32(self.fixed, 0, &Spec::words(specs))
    }
}

/// Which positions of training step `step`'s batch of `batch` frames are mirrored (`--flip
/// share`): a counter RNG keyed by (seed, epoch, step, position), so a resumed run mirrors what
/// a straight run would. A share of 0 mirrors none (an empty list).
pub fn mirrored(share: f32, seed: u64, epoch: usize, step: usize, batch: usize) -> Vec<bool> {
    use crate::perturb::rng::{STREAM_FLIP, pcg_hash, rng_key, uniform};
    if share <= 0.0 {
        return Vec::new();
    }
    let key = (seed as u32) ^ pcg_hash((seed >> 32) as u32 ^ pcg_hash(epoch as u32));
    (0..batch).map(|b| uniform(rng_key(key, STREAM_FLIP, (step * batch + b) as u32)) < share).collect()
}

/// What the Unseen corruptions read on the backend: their tables for the frame size and the
/// frost texels (uploaded once), and per batch the specs and fog maps the host draws.
pub struct UnseenStage {
    tables: Tables,
    textures: Textures,
    batch: usize,
    table_buf: BufId,
    frost: BufId,
    specs: BufId,
    fog: BufId,
}

impl UnseenStage {
    pub fn new(session: &mut Session, batch: usize, textures: Textures) -> Result<UnseenStage> {
        let (h, w) = (crate::frame::HEIGHT, crate::frame::WIDTH);
        let tables = Tables::new(h, w)?;
        textures.check(h, w)?;
        let backend = &mut session.backend;
        let table_buf = backend.alloc(tables.words.len(), DType::U32, "unseen tables")?;
        let frost = backend.alloc(textures.texels.len().max(1), DType::U32, "frost texels")?;
        backend.write_u32(table_buf, 0, &tables.words)?;
        backend.write_u32(frost, 0, &textures.texels)?;
        let specs = backend.alloc(batch * UNSEEN_SPEC_WORDS, DType::U32, "unseen specs")?;
        let fog = backend.alloc(batch * h * w, DType::F32, "fog maps")?;
        Ok(UnseenStage { tables, textures, batch, table_buf, frost, specs, fog })
    }

    /// Corrupt the gathered batch of `input` into the session's network input.
    pub fn op(&self, input: &InputStage, session: &Session) -> Op {
        Corrupt {
            batch: self.batch,
            height: crate::frame::HEIGHT,
            width: crate::frame::WIDTH,
            specs: View::whole(self.specs),
            source: input.gathered(),
            tables: View::whole(self.table_buf),
            fog: View::whole(self.fog),
            frost: View::whole(self.frost),
            network: Some(session.built.value(session.net.image)),
            bytes: None,
        }
        .op()
    }

    /// The next run corrupts every image of the batch by `corruption` at `severity`, image i's
    /// draws keyed by `keys[i]`.
    pub fn set(&self, session: &mut Session, corruption: Corruption, severity: u32, keys: &[u32]) -> Result<()> {
        let specs: Vec<UnseenSpec> =
            keys.iter().map(|&k| UnseenSpec::draw(corruption, severity, k, &self.tables, &self.textures)).collect();
        session.backend.write_u32(self.specs, 0, &UnseenSpec::words(&specs))?;
        if corruption == Corruption::Fog {
            let (h, w) = (crate::frame::HEIGHT, crate::frame::WIDTH);
            session.backend.write_f32(self.fog, 0, &fog_maps(&specs, h, w))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::mirrored;

    #[test]
    fn flips_follow_the_share_and_the_seed() {
        assert!(mirrored(0.0, 1, 0, 0, 64).is_empty());
        assert!(mirrored(1.0, 1, 0, 0, 64).iter().all(|&m| m));
        let half: Vec<bool> = (0..100).flat_map(|step| mirrored(0.5, 1, 3, step, 100)).collect();
        let share = half.iter().filter(|&&m| m).count() as f64 / half.len() as f64;
        assert!((share - 0.5).abs() < 0.02, "a share of 0.5 mirrored {share}");
        assert_eq!(mirrored(0.5, 1, 3, 7, 32), mirrored(0.5, 1, 3, 7, 32));
        assert_ne!(mirrored(0.5, 1, 3, 7, 32), mirrored(0.5, 1, 4, 7, 32), "epochs differ");
        assert_ne!(mirrored(0.5, 1, 3, 7, 32), mirrored(0.5, 2, 3, 7, 32), "seeds differ");
    }
}
