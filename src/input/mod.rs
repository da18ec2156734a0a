//! The input stage of every step (training, evaluation, benchmarks), on the GPU: gather the
//! batch from the resident data set by index, draw each image's perturbation (the AutoJoin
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
    pub batch: usize,
    indices: BufId,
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
        let backend = &mut session.backend;
        let resident = Resident::upload(backend, data, None)?;
        let words = resident.image_words;
        let stage = InputStage {
            indices: backend.alloc(batch, DType::U32, "batch indices")?,
            packed: backend.alloc(batch * words, DType::U32, "batch images")?,
            drawn: backend.alloc(batch * SPEC_WORDS, DType::U32, "scheduled specs")?,
            fixed: backend.alloc(batch * SPEC_WORDS, DType::U32, "fixed specs")?,
            schedule: backend.alloc(SCHEDULE_WORDS, DType::U32, "schedule")?,
            resident,
            labels: data.labels.clone(),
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
        self.resident.gather(View::whole(self.indices), View::whole(self.packed), self.batch).op()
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
        let idx: Vec<u32> = indices.iter().map(|&i| i as u32).collect();
        let labels: Vec<f32> = indices.iter().map(|&i| self.labels[i]).collect();
        session.backend.write_u32(self.indices, 0, &idx)?;
        session.set_labels(&labels.repeat(session.batch() / self.batch))
    }

    pub fn set_schedule(&self, session: &mut Session, words: &[u32]) -> Result<()> {
        session.backend.write_u32(self.schedule, 0, words)
    }

    pub fn set_fixed_specs(&self, session: &mut Session, specs: &[Spec]) -> Result<()> {
        session.backend.write_u32(self.fixed, 0, &Spec::words(specs))
    }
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
