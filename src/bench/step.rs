//! The training step's benchmarks: one step of the Standard and AutoJoin graphs, timed on a
//! target, and the GPU's dispatch-by-dispatch profile.

use rand::{Rng, SeedableRng};

use super::{Target, mib};
use crate::error::{Error, Result};
use crate::gpu::median;
use crate::graph::Precision;
use crate::ops::Backend;

/// Throughput of one training step.
#[derive(Clone, Copy, Debug)]
pub struct StepFigure {
    pub seconds: f64,
    pub img_per_s: f64,
    pub gflops: f64,
    /// GPU storage the step's session allocated: network, parameters, Adam moments and the
    /// temporaries its programs hold.
    pub memory_bytes: u64,
    /// GPU dispatches the step records (ops on the CPU).
    pub dispatches: usize,
}

impl StepFigure {
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({ "img_per_s": self.img_per_s, "gflops": self.gflops, "ms": self.seconds * 1e3,
            "gpu_memory_mib": mib(self.memory_bytes), "dispatches": self.dispatches })
    }
}

/// A session of `objective` at `batch` on `target` with a random batch loaded and one step run
/// (warm-up: the first run includes the driver's shader compilation).
pub(super) fn warm_session(
    target: &Target,
    model: crate::models::Model,
    objective: crate::models::Objective,
    precision: Precision,
    batch: usize,
) -> Result<crate::models::Session> {
    use crate::frame::LEN as IMAGE_LEN;
    use crate::models::Session;
    let mut net = model.net(batch, objective, crate::ops::nn::loss::LossKind::L1, false)?;
    net.graph = net.graph.with_precision(precision);
    let mut session = Session::new(target.backend()?, net, 1, Default::default())?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let images: Vec<f32> = (0..batch * IMAGE_LEN).map(|_| rng.random_range(0.0..1.0)).collect();
    let labels: Vec<f32> = (0..batch).map(|_| rng.random_range(-1.0..1.0)).collect();
    session.set_images(&images, None)?;
    session.set_labels(&labels)?;
    session.train_step()?;
    session.backend.sync()?;
    Ok(session)
}

fn train_dispatches(session: &crate::models::Session) -> Result<Vec<&crate::gpu::Dispatch>> {
    Ok(session
        .program(crate::models::TRAIN)
        .ok_or_else(|| Error::invalid("the session has no training step"))?
        .dispatches())
}

/// Median times of the training steps of each (objective, precision) at `batch` on `target`.
/// The cases are timed in turn, rep by rep, so that a slow spell of a shared machine hits them
/// alike.
pub fn steps(
    target: &Target,
    model: crate::models::Model,
    cases: &[(crate::models::Objective, Precision)],
    batch: usize,
    reps: usize,
) -> Result<Vec<StepFigure>> {
    let mut memory = Vec::new();
    let mut sessions = Vec::new();
    for &(objective, precision) in cases {
        let before = target.storage_bytes();
        let session = warm_session(target, model, objective, precision, batch)?;
        memory.push(match target {
            Target::Gpu(gpu) => gpu.storage_bytes() - before,
            Target::Native(_) => session.backend.host_buffer_bytes(),
        });
        sessions.push(session);
    }
    let mut samples = vec![Vec::new(); sessions.len()];
    for _ in 0..reps {
        for (session, times) in sessions.iter().zip(&mut samples) {
            times.push(target.time(session, crate::models::TRAIN)?);
        }
    }
    sessions
        .iter()
        .zip(samples)
        .zip(memory)
        .map(|((session, times), memory_bytes)| {
            let seconds = median(&times);
            let gflops = session.flops_per_step() / seconds / 1e9;
            let dispatches = session.program(crate::models::TRAIN).map_or(0, |p| p.len());
            Ok(StepFigure { seconds, img_per_s: batch as f64 / seconds, gflops, memory_bytes, dispatches })
        })
        .collect()
}

/// Dispatches of the training step of `objective` at `batch` with every activation a node of
/// its own (what `bench step --profile` sets beside the fused step's count).
pub fn unfused_step_dispatches(
    gpu: &std::sync::Arc<crate::gpu::Gpu>,
    model: crate::models::Model,
    objective: crate::models::Objective,
    batch: usize,
) -> Result<usize> {
    let mut net = model.net(batch, objective, crate::ops::nn::loss::LossKind::L1, false)?;
    net.graph = net.graph.without_fused_epilogues();
    let session = crate::models::Session::new(Backend::gpu(gpu.clone())?, net, 1, Default::default())?;
    Ok(train_dispatches(&session)?.len())
}

/// Per-dispatch GPU time of the training step of `objective`, in program order (`bench step
/// --profile`): which kernels the step's time goes to.
pub fn step_profile(
    gpu: &std::sync::Arc<crate::gpu::Gpu>,
    model: crate::models::Model,
    objective: crate::models::Objective,
    batch: usize,
) -> Result<Vec<(String, f64)>> {
    let session = warm_session(&Target::Gpu(gpu.clone()), model, objective, Precision::F32, batch)?;
    let mut out = Vec::new();
    for d in train_dispatches(&session)? {
        gpu.time(&[d], 1)?;
        out.push((d.label().to_string(), median(&gpu.time(&[d], 3)?)));
    }
    Ok(out)
}
