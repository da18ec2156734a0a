//! `autojoin bench kernels`: throughput of each kernel on the chosen adapter and of the same op
//! on the CPU reference, at the sizes training uses.

mod all;
mod report;
mod step;
mod target;

pub use all::{AllReport, Section, all};
pub use report::{attack_report, epoch_report, eval_report, kernels_report, perturb_report, step_report};
use step::warm_session;
pub use step::{StepFigure, step_profile, steps, unfused_step_dispatches};
pub use target::{Target, precisions};

use rand::{Rng, SeedableRng};

use crate::error::{Error, Result};
use crate::gpu::median;
use crate::graph::Precision;
use crate::ops::nn::activation::{Activation, Kind};
use crate::ops::nn::elementwise::Elementwise;
use crate::ops::nn::linear::Linear;
use crate::ops::nn::matmul::Matmul;
use crate::ops::nn::reduce::SumAxis;
use crate::ops::nn::tiling::Tiling;
use crate::ops::{Backend, DType, Op, View};

/// One batch of 128 images of 3x66x200, the size elementwise work runs at in training.
pub const BATCH_PIXELS: usize = 128 * crate::frame::LEN;

/// What a measurement counts: floating-point operations or bytes moved.
#[derive(Clone, Copy, Debug)]
pub enum Work {
    Flops(f64),
    Bytes(f64),
}

#[derive(Clone, Debug)]
pub struct KernelFigure {
    pub name: String,
    pub shape: String,
    pub work: Work,
    pub gpu_seconds: Option<f64>,
    /// The native CPU backend.
    pub native_seconds: Option<f64>,
    /// The reference loops.
    pub cpu_seconds: Option<f64>,
}

impl KernelFigure {
    /// GFLOP/s or GB/s (both 1e9 per second) of a timing.
    pub fn rate(&self, seconds: Option<f64>) -> Option<f64> {
        let amount = match self.work {
            Work::Flops(f) | Work::Bytes(f) => f,
        };
        seconds.map(|s| amount / s / 1e9)
    }

    pub fn unit(&self) -> &'static str {
        match self.work {
            Work::Flops(_) => "GFLOP/s",
            Work::Bytes(_) => "GB/s",
        }
    }

    pub fn to_json(&self) -> serde_json::Value {
        let key = match self.work {
            Work::Flops(_) => "gflops",
            Work::Bytes(_) => "gbps",
        };
        let mut o = serde_json::Map::new();
        o.insert("name".into(), self.name.clone().into());
        o.insert("shape".into(), self.shape.clone().into());
        o.insert(key.into(), self.rate(self.gpu_seconds).into());
        o.insert(format!("native_{key}"), self.rate(self.native_seconds).into());
        o.insert(format!("cpu_{key}"), self.rate(self.cpu_seconds).into());
        o.insert("gpu_ms".into(), self.gpu_seconds.map(|s| s * 1e3).into());
        o.insert("native_ms".into(), self.native_seconds.map(|s| s * 1e3).into());
        o.insert("cpu_ms".into(), self.cpu_seconds.map(|s| s * 1e3).into());
        serde_json::Value::Object(o)
    }
}

/// A benchmark case: buffers to allocate (random-filled) and the op over them.
struct Case {
    name: &'static str,
    shape: String,
    work: Work,
    buffers: Vec<usize>,
    op: fn(&[View]) -> Op,
}

fn cases() -> Vec<Case> {
    let n = BATCH_PIXELS;
    let bytes = |k: usize| Work::Bytes((k * n * 4) as f64);
    let mm = |m: usize, nn: usize, k: usize| Work::Flops(2.0 * (m * nn * k) as f64);
    vec![
        Case {
            name: "fill",
            shape: format!("{n}"),
            work: bytes(1),
            buffers: vec![n],
            op: |v| Elementwise::fill(v[0], BATCH_PIXELS, 0.5),
        },
        Case {
            name: "scale",
            shape: format!("{n}"),
            work: bytes(2),
            buffers: vec![n, n],
            op: |v| Elementwise::scale(v[0], v[1], BATCH_PIXELS, 2.0),
        },
        Case {
            name: "add",
            shape: format!("{n}"),
            work: bytes(3),
            buffers: vec![n, n, n],
            op: |v| Elementwise::add(v[0], v[1], v[2], BATCH_PIXELS, 1.0, 1.0),
        },
        Case {
            name: "axpy",
            shape: format!("{n}"),
            work: bytes(3),
            buffers: vec![n, n],
            op: |v| Elementwise::axpy(v[0], v[1], BATCH_PIXELS, 0.5),
        },
        Case {
            name: "elu_forward",
            shape: format!("{n}"),
            work: bytes(2),
            buffers: vec![n, n],
            op: |v| Activation::forward(Kind::Elu, v[0], v[1], BATCH_PIXELS),
        },
        Case {
            name: "sigmoid_backward",
            shape: format!("{n}"),
            work: bytes(3),
            buffers: vec![n, n, n],
            op: |v| Activation::backward(Kind::Sigmoid, v[0], v[1], v[2], BATCH_PIXELS, false),
        },
        Case {
            name: "sum_total",
            shape: format!("{n}"),
            work: bytes(1),
            buffers: vec![n, 1],
            op: |v| SumAxis::total(v[0], v[1], BATCH_PIXELS, 1.0),
        },
        Case {
            name: "sum_columns",
            shape: "128x4160".into(),
            work: Work::Bytes((128 * 4160 * 4) as f64),
            buffers: vec![128 * 4160, 4160],
            op: |v| SumAxis::columns(v[0], v[1], 128, 4160, false),
        },
        Case {
            name: "matmul",
            shape: "512x512x512".into(),
            work: mm(512, 512, 512),
            buffers: vec![512 * 512, 512 * 512, 512 * 512],
            op: |v| Matmul::new(v[0], v[1], v[2], 512, 512, 512).op(),
        },
        Case {
            name: "linear_forward fc1",
            shape: "128x1152 -> 100".into(),
            work: mm(128, 100, 1152),
            buffers: vec![128 * 1152, 100 * 1152, 100, 128 * 100],
            op: |v| fc1(v).forward(v[0], v[3]),
        },
        Case {
            name: "linear_backward_input fc1",
            shape: "128x100 -> 1152".into(),
            work: mm(128, 1152, 100),
            buffers: vec![128 * 100, 100 * 1152, 100, 128 * 1152],
            op: |v| fc1(v).backward_input((v[0], None), v[3], false),
        },
        Case {
            name: "linear_backward_weight fc1",
            shape: "100x1152 over 128".into(),
            work: mm(100, 1152, 128),
            buffers: vec![128 * 1152, 128 * 100, 100 * 1152, 100],
            op: |v| {
                fc1(&[v[0], v[2], v[3]])
                    .backward_params(v[0], (v[1], None), crate::ops::Dest { view: v[2], accumulate: false }, None)
                    .remove(0)
            },
        },
        Case {
            name: "linear_forward decoder fc",
            shape: "128x50 -> 4160".into(),
            work: mm(128, 4160, 50),
            buffers: vec![128 * 50, 4160 * 50, 4160, 128 * 4160],
            op: |v| {
                Linear { batch: 128, inputs: 50, outputs: 4160, weight: v[1], bias: Some(v[2]) }.forward(v[0], v[3])
            },
        },
    ]
}

fn fc1(v: &[View]) -> Linear {
    Linear { batch: 128, inputs: 1152, outputs: 100, weight: v[1], bias: Some(v[2]) }
}

fn time_case(backend: &mut Backend, case: &Case, reps: usize) -> Result<f64> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let mut views = Vec::new();
    for &len in &case.buffers {
        let id = backend.alloc(len, DType::F32, case.name)?;
        let data: Vec<f32> = (0..len).map(|_| rng.random_range(-1.0..1.0)).collect();
        backend.write_f32(id, 0, &data)?;
        views.push(View::whole(id));
    }
    let program = backend.compile(&[(case.op)(&views)])?;
    match backend {
        Backend::Gpu(mem) => {
            let dispatches = program.dispatches();
            mem.gpu.time(&dispatches, 2)?; // warm-up: first runs include the driver's compilation
            Ok(median(&mem.gpu.time(&dispatches, reps)?))
        }
        Backend::Cpu(_) => {
            let mut samples = Vec::new();
            if backend.is_native() {
                backend.run(&program)?; // warm-up: first touches of fresh buffers fault pages in
            }
            for _ in 0..reps {
                let start = std::time::Instant::now();
                backend.run(&program)?;
                samples.push(start.elapsed().as_secs_f64());
            }
            Ok(median(&samples))
        }
    }
}

/// Time every kernel on `gpu` (if any), on the native CPU backend (`native`, if given) and on
/// the CPU reference (`with_cpu`).
pub fn kernels(gpu: Option<&mut Backend>, native: Option<&mut Backend>, with_cpu: bool) -> Result<Vec<KernelFigure>> {
    let mut cpu = Backend::cpu();
    let mut native = native;
    let mut gpu = gpu;
    if let Some(b) = &gpu
        && !b.is_gpu()
    {
        return Err(Error::invalid("bench kernels needs a GPU backend for the GPU column"));
    }
    let mut figures = Vec::new();
    for case in cases() {
        let gpu_seconds = match gpu.as_deref_mut() {
            Some(b) => Some(time_case(b, &case, 7)?),
            None => None,
        };
        let native_seconds = match native.as_deref_mut() {
            Some(b) => Some(time_case(b, &case, 7)?),
            None => None,
        };
        let cpu_seconds = if with_cpu { Some(time_case(&mut cpu, &case, 1)?) } else { None };
        figures.push(KernelFigure {
            name: case.name.into(),
            shape: case.shape,
            work: case.work,
            gpu_seconds,
            native_seconds,
            cpu_seconds,
        });
    }
    Ok(figures)
}

/// Matmul GFLOP/s of a square product under several tilings (for tuning on a new adapter).
pub fn matmul_tilings(backend: &mut Backend, size: usize, tilings: &[Tiling]) -> Result<Vec<(Tiling, f64)>> {
    let mut out = Vec::new();
    let mut ids = Vec::new();
    for _ in 0..3 {
        let id = backend.alloc(size * size, DType::F32, "matmul tuning")?;
        backend.write_f32(id, 0, &vec![0.5; size * size])?;
        ids.push(View::whole(id));
    }
    let Backend::Gpu(mem) = &*backend else {
        return Err(Error::invalid("tiling needs a GPU backend"));
    };
    for &tiling in tilings {
        let op = Matmul { tiling: Some(tiling), ..Matmul::new(ids[0], ids[1], ids[2], size, size, size) }.op();
        let program = backend.compile(&[op])?;
        let dispatches = program.dispatches();
        mem.gpu.time(&dispatches, 1)?;
        let s = median(&mem.gpu.time(&dispatches, 5)?);
        out.push((tiling, 2.0 * (size as f64).powi(3) / s / 1e9));
    }
    Ok(out)
}

/// GFLOP/s of one square `size`³ matmul on a CPU backend (the median of 5 after a warm-up).
pub fn matmul_gflops(backend: &mut Backend, size: usize) -> Result<f64> {
    let mut ids = Vec::new();
    for _ in 0..3 {
        let id = backend.alloc(size * size, DType::F32, "matmul")?;
        backend.write_f32(id, 0, &vec![0.5; size * size])?;
        ids.push(View::whole(id));
    }
    let program = backend.compile(&[Matmul::new(ids[0], ids[1], ids[2], size, size, size).op()])?;
    let mut samples = Vec::new();
    for _ in 0..6 {
        let start = std::time::Instant::now();
        backend.run(&program)?;
        backend.sync()?;
        samples.push(start.elapsed().as_secs_f64());
    }
    Ok(2.0 * (size as f64).powi(3) / median(&samples[1..]) / 1e9)
}

/// Times (medians) of crafting one batch with FGSM and with PGD on a PilotNet, measured rep by
/// rep beside one Standard training step of the same batch.
#[derive(Clone, Copy, Debug)]
pub struct AttackFigures {
    pub standard_step: f64,
    pub fgsm: f64,
    pub pgd: f64,
}

pub fn attacks(target: &Target, batch: usize, reps: usize, steps: usize) -> Result<AttackFigures> {
    use crate::eval::{AttackMethod, attack_ops};
    let standard = warm_session(
        target,
        crate::models::Model::Pilotnet,
        crate::models::Objective::Regression,
        Precision::F32,
        batch,
    )?;
    let mut net = crate::models::pilotnet(batch, crate::models::Objective::Regression)?;
    net.graph.want_grad(net.tensors.image);
    let mut source = crate::models::Session::new(target.backend()?, net, 1, Default::default())?;
    let clean = source.backend.alloc(batch * crate::frame::LEN, DType::F32, "bench clean image")?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let images: Vec<f32> = (0..batch * crate::frame::LEN).map(|_| rng.random_range(0.0..1.0)).collect();
    source.set_images(&images, None)?;
    source.set_labels(&vec![0.5; batch])?;
    for (name, method) in [("fgsm", AttackMethod::Fgsm), ("pgd", AttackMethod::Pgd)] {
        source.compile(name, &attack_ops(&source, View::whole(clean), method, 0.05, steps, 1))?;
    }
    for name in ["fgsm", "pgd"] {
        target.time(&source, name)?; // warm-up: the driver compiles on first use
    }
    let mut samples = [Vec::new(), Vec::new(), Vec::new()];
    for _ in 0..reps {
        samples[0].push(target.time(&standard, crate::models::TRAIN)?);
        samples[1].push(target.time(&source, "fgsm")?);
        samples[2].push(target.time(&source, "pgd")?);
    }
    Ok(AttackFigures { standard_step: median(&samples[0]), fgsm: median(&samples[1]), pgd: median(&samples[2]) })
}

pub struct PerturbFigures {
    /// The training ops (the AutoJoin schedule at c = 1).
    pub gpu_seconds: Option<f64>,
    pub native_seconds: f64,
    pub cpu_seconds: f64,
    /// The Unseen mix: the eight corruptions at every severity in turn.
    pub unseen_gpu_seconds: Option<f64>,
    pub unseen_native_seconds: f64,
    pub unseen_cpu_seconds: f64,
    /// The lighting mix: the four lighting changes at every severity in turn.
    pub lighting_gpu_seconds: Option<f64>,
    pub lighting_native_seconds: f64,
    pub lighting_cpu_seconds: f64,
}

/// One `Perturb` of `batch` packed images `source` by the spec words `specs`, into the network
/// input and the clean target.
fn perturb_ops(backend: &mut Backend, source: &[u32], specs: &[u32], batch: usize) -> Result<Vec<Op>> {
    use crate::ops::augment::perturb::Perturb;
    let (h, w) = (crate::frame::HEIGHT, crate::frame::WIDTH);
    let src = backend.alloc(source.len(), DType::U32, "bench source")?;
    let sp = backend.alloc(specs.len(), DType::U32, "bench specs")?;
    let net = backend.alloc(batch * h * w * 3, DType::F32, "bench network input")?;
    let clean = backend.alloc(batch * h * w * 3, DType::F32, "bench clean")?;
    backend.write_u32(src, 0, source)?;
    backend.write_u32(sp, 0, specs)?;
    let op = Perturb {
        batch,
        height: h,
        width: w,
        specs: View::whole(sp),
        source: View::whole(src),
        unpacked_source: false,
        only: None,
        network: Some(View::whole(net)),
        bytes: None,
        clean: Some(View::whole(clean)),
    };
    Ok(vec![op.op()])
}

/// Time of perturbing a mixed batch of random 66x200 images, by the training ops (the AutoJoin
/// schedule at c = 1), by the Unseen mix and by the lighting mix: the GPU median of 5 after a
/// warm-up, and one run each on the native CPU backend and the CPU reference.
pub fn perturb(mut gpu: Option<&mut Backend>, batch: usize) -> Result<PerturbFigures> {
    use crate::ops::augment::perturb::image_words;
    use crate::ops::augment::unseen::Corrupt;
    use crate::perturb::light::{LEVELS, Lighting};
    use crate::perturb::unseen::{self, Corruption, SEVERITIES, Tables, UNSEEN_SPEC_WORDS, UnseenSpec};
    use crate::perturb::{Perturbation, Spec};
    let (h, w) = (crate::frame::HEIGHT, crate::frame::WIDTH);
    let mut schedule = crate::perturb::Schedule::autojoin(1);
    schedule.hi = 1.0;
    let specs = Spec::words(&schedule.specs(0, 0, batch as u32, crate::perturb::Draw::Schedule));
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let source: Vec<u32> = (0..batch * image_words(h, w)).map(|_| rng.random()).collect();
    let tables = Tables::new(h, w)?;
    let textures = unseen::frost::Textures::builtin()?;
    let mix: Vec<(Corruption, u32)> = Corruption::ALL.iter().flat_map(|&c| SEVERITIES.map(move |s| (c, s))).collect();
    let unseen_specs: Vec<UnseenSpec> = (0..batch)
        .map(|i| {
            let (c, s) = mix[i % mix.len()];
            UnseenSpec::draw(c, s, i as u32, &tables, &textures)
        })
        .collect();
    let lit: Vec<Spec> = (0..batch)
        .map(|i| {
            let (l, t) = (Lighting::ALL[i % 4], LEVELS[(i / 4) % LEVELS.len()]);
            Perturbation::Light(l).spec(t).with_noise_key(i as u32)
        })
        .collect();
    let lit = Spec::words(&lit);
    let training = |backend: &mut Backend| perturb_ops(backend, &source, &specs, batch);
    let lighting = |backend: &mut Backend| perturb_ops(backend, &source, &lit, batch);
    let corruptions = |backend: &mut Backend| -> Result<Vec<Op>> {
        let src = backend.alloc(source.len(), DType::U32, "bench source")?;
        let sp = backend.alloc(batch * UNSEEN_SPEC_WORDS, DType::U32, "bench unseen specs")?;
        let table_buf = backend.alloc(tables.words.len(), DType::U32, "bench tables")?;
        let fog = backend.alloc(batch * h * w, DType::F32, "bench fog maps")?;
        let frost = backend.alloc(textures.texels.len(), DType::U32, "bench frost")?;
        let net = backend.alloc(batch * h * w * 3, DType::F32, "bench network input")?;
        backend.write_u32(src, 0, &source)?;
        backend.write_u32(sp, 0, &UnseenSpec::words(&unseen_specs))?;
        backend.write_u32(table_buf, 0, &tables.words)?;
        backend.write_f32(fog, 0, &unseen::fog_maps(&unseen_specs, h, w))?;
        backend.write_u32(frost, 0, &textures.texels)?;
        let views = [sp, src, table_buf, fog, frost].map(View::whole);
        let [specs, source, tables, fog, frost] = views;
        let op = Corrupt {
            batch,
            height: h,
            width: w,
            specs,
            source,
            tables,
            fog,
            frost,
            network: Some(View::whole(net)),
            bytes: None,
        };
        Ok(vec![op.op()])
    };
    let time_on = |backend: &mut Backend, reps: usize, ops: &dyn Fn(&mut Backend) -> Result<Vec<Op>>| -> Result<f64> {
        let ops = ops(backend)?;
        let program = backend.compile(&ops)?;
        match backend {
            Backend::Gpu(mem) => {
                mem.gpu.time(&program.dispatches(), 1)?;
                Ok(median(&mem.gpu.time(&program.dispatches(), reps)?))
            }
            Backend::Cpu(_) => {
                let start = std::time::Instant::now();
                backend.run(&program)?;
                Ok(start.elapsed().as_secs_f64())
            }
        }
    };
    let mut on_gpu = |ops: &dyn Fn(&mut Backend) -> Result<Vec<Op>>| match gpu.as_deref_mut() {
        Some(b) => time_on(b, 5, ops).map(Some),
        None => Ok(None),
    };
    let gpu_seconds = on_gpu(&training)?;
    let unseen_gpu_seconds = on_gpu(&corruptions)?;
    let lighting_gpu_seconds = on_gpu(&lighting)?;
    let native = crate::ops::native::Threads::new(None)?;
    let native_seconds = time_on(&mut Backend::native(native.clone()), 1, &training)?;
    let unseen_native_seconds = time_on(&mut Backend::native(native.clone()), 1, &corruptions)?;
    let lighting_native_seconds = time_on(&mut Backend::native(native), 1, &lighting)?;
    let cpu_seconds = time_on(&mut Backend::cpu(), 1, &training)?;
    let unseen_cpu_seconds = time_on(&mut Backend::cpu(), 1, &corruptions)?;
    let lighting_cpu_seconds = time_on(&mut Backend::cpu(), 1, &lighting)?;
    Ok(PerturbFigures {
        gpu_seconds,
        native_seconds,
        cpu_seconds,
        unseen_gpu_seconds,
        unseen_native_seconds,
        unseen_cpu_seconds,
        lighting_gpu_seconds,
        lighting_native_seconds,
        lighting_cpu_seconds,
    })
}

/// Bytes in MiB.
pub fn mib(bytes: u64) -> f64 {
    bytes as f64 / (1u64 << 20) as f64
}

/// One method's timed epoch.
#[derive(Clone, Debug)]
pub struct EpochFigure {
    pub method: crate::train::Method,
    pub seconds: f64,
    pub images_per_second: f64,
    /// The run's GPU storage (see [`crate::train::TrainOutcome::gpu_storage_bytes`]).
    pub gpu_mib: Option<f64>,
    pub adapter: String,
}

impl EpochFigure {
    pub fn to_json(&self, standard_seconds: f64) -> serde_json::Value {
        serde_json::json!({"seconds": self.seconds, "img_per_s": self.images_per_second,
            "over_standard": self.seconds / standard_seconds, "gpu_memory_mib": self.gpu_mib})
    }

    /// `name  epoch 9.3 s, 34.4 img/s, 1.00x Standard, 212 MiB`
    pub fn line(&self, standard_seconds: f64) -> String {
        let memory = self.gpu_mib.map_or(String::new(), |m| format!(", {m:.0} MiB"));
        format!(
            "{:<9} epoch {:.1} s, {:.1} img/s, {:.2}x Standard{memory}",
            self.method.name(),
            self.seconds,
            self.images_per_second,
            self.seconds / standard_seconds
        )
    }
}

/// Wall time (seconds, images/s) and GPU storage of one epoch of each of `methods` on `data` at
/// `batch`, each a real training run into a temporary folder (validation and checkpointing
/// included), and the adapter's name. Each run trains the few epochs its recipe's
/// [`crate::train::Recipe::benchmark`] asks for and reports the one it names (not the first,
/// which also pays for the driver compiling every pipeline on first use). A Shen et al. epoch
/// is one pass over its 10x set (the clean frames and 9 copies); an AdvBN epoch one of phase 2.
pub fn epochs(
    data: &crate::data::Dataset,
    name: &str,
    model: crate::models::Model,
    batch: usize,
    device: crate::device::DeviceChoice,
    methods: &[crate::train::Method],
) -> Result<Vec<EpochFigure>> {
    use crate::train::{self, Quiet, TrainConfig};
    let dir = std::env::temp_dir().join(format!("autojoin-bench-epoch-{}", std::process::id()));
    let mut figures = Vec::new();
    for &method in methods {
        let mut config = TrainConfig {
            data: name.into(),
            method,
            model,
            batch_size: batch,
            out: dir.join(method.name()),
            ..TrainConfig::default()
        };
        let timed = method.recipe().benchmark(&mut config);
        let outcome = train::train(&config, Some(data.clone()), device, train::Start::Replace, &mut Quiet)?;
        let e = &outcome.epochs[timed];
        figures.push(EpochFigure {
            method,
            seconds: e.seconds,
            images_per_second: e.images_per_second,
            gpu_mib: outcome.gpu_storage_bytes.map(mib),
            adapter: outcome.adapter,
        });
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(figures)
}

/// Seconds to render `count` synthetic frames at SullyChen's size and at the network's.
pub fn synth(count: usize) -> Vec<((usize, usize), f64)> {
    use crate::data::synthetic;
    use crate::frame::{HEIGHT, WIDTH};
    [synthetic::SULLYCHEN_SIZE, (WIDTH, HEIGHT)]
        .into_iter()
        .map(|(w, h)| {
            let start = std::time::Instant::now();
            synthetic::render_many(0, count, w, h);
            ((w, h), start.elapsed().as_secs_f64())
        })
        .collect()
}

/// Throughput of the evaluation: `frames` test frames through every case of `suites`.
#[derive(Clone, Debug)]
pub struct EvalFigure {
    pub frames: usize,
    pub cases: usize,
    pub batch: usize,
    /// From the first case's start to the last case's end (model load, frames and pipeline
    /// compilation excluded).
    pub seconds: f64,
    pub adapter: String,
}

impl EvalFigure {
    /// Test images (frames x cases) per second.
    pub fn images_per_s(&self) -> f64 {
        (self.frames * self.cases) as f64 / self.seconds
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({ "frames": self.frames, "cases": self.cases, "batch_size": self.batch,
            "seconds": self.seconds, "img_per_s": self.images_per_s() })
    }
}

/// Time the evaluation of a PilotNet (Standard, one epoch on a few synthetic frames) on
/// `frames` synthetic test frames at `batch`, every case of `suites`, as `eval` runs it.
pub fn evaluation(
    device: crate::device::DeviceChoice,
    frames: usize,
    batch: usize,
    suites: &[crate::eval::Suite],
) -> Result<EvalFigure> {
    use crate::train::{self, Quiet, TrainConfig};
    if frames == 0 || batch == 0 {
        return Err(Error::setting("--frames", "--frames and --batch-size must be positive"));
    }
    let dir = std::env::temp_dir().join(format!("autojoin-bench-eval-{}", std::process::id()));
    // Enough frames that the training split makes one batch.
    let config = TrainConfig {
        data: format!("synthetic:{}", (2 * batch).max(64)),
        method: train::Method::parse("standard")?,
        epochs: 1,
        batch_size: batch,
        out: dir.clone(),
        ..TrainConfig::default()
    };
    let outcome = train::train(&config, None, device, train::Start::Replace, &mut Quiet);
    let timed = outcome.and_then(|outcome| {
        let request = crate::eval::EvalRequest {
            source: Some(format!("synthetic:{frames}")),
            suites: suites.to_vec(),
            ..Default::default()
        };
        let mut first = None;
        let report = crate::eval::evaluate(&dir, request, device, &mut |_, _, _| {
            first.get_or_insert_with(std::time::Instant::now);
        })?;
        let seconds = first.map_or(0.0, |t| t.elapsed().as_secs_f64());
        Ok((report.cases.len(), seconds, outcome.adapter))
    });
    let _ = std::fs::remove_dir_all(&dir);
    let (cases, seconds, adapter) = timed?;
    Ok(EvalFigure { frames, cases, batch: batch.min(frames), seconds, adapter })
}
