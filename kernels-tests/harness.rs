//! Shared machinery for kernel-vs-CPU tests (docs/testing.md): seeded random inputs whose seed is
//! printed on failure, NaN-poisoned GPU outputs, and a relative-L2 tolerance stated per test.

use std::sync::{Arc, Mutex, OnceLock};

use autojoin::gpu::Gpu;
use autojoin::ops::{Backend, BufId, DType, Op, View};
use rand::{Rng, SeedableRng};

/// The one device every test shares (pipelines compile once per process). A missing adapter
/// fails the test: CI must run these, not skip them. Under `AUTOJOIN_VALIDATE=1` wgpu's and the
/// validation layer's warnings and errors are collected, and the next [`Pair::run`] fails on them.
pub fn gpu() -> Arc<Gpu> {
    static GPU: OnceLock<Arc<Gpu>> = OnceLock::new();
    GPU.get_or_init(|| {
        if autojoin::gpu::adapter::validating() && log::set_logger(&Reports).is_ok() {
            log::set_max_level(log::LevelFilter::Warn);
        }
        match Gpu::new(autojoin::ops::needs::request) {
            Ok(gpu) => Arc::new(gpu),
            Err(e) => panic!("kernel tests need a GPU adapter (lavapipe is enough): {e}"),
        }
    })
    .clone()
}

/// Whether the shared device stores halves (`SHADER_F16`). Where it does not (wgpu's GL
/// backend), the f16 tests check that the refusal comes up front and names the missing feature,
/// and say on stderr that they ran without halves (`--show-output` prints it).
pub fn halves_here(test: &str) -> bool {
    let device = gpu();
    if device.has_f16() {
        return true;
    }
    let mut backend = Backend::gpu(device).unwrap();
    let refused = backend.alloc(1, DType::F16, "probe").expect_err("a device without SHADER_F16 refuses halves");
    assert!(refused.to_string().contains("SHADER_F16"), "{test}: {refused}");
    eprintln!("{test}: no f16 on {}: {refused}", backend.name());
    false
}

/// What wgpu and the validation layer reported (warnings and errors), not yet failed on.
static REPORTED: Mutex<Vec<String>> = Mutex::new(Vec::new());

struct Reports;

impl log::Log for Reports {
    /// But for EGL's report of each display it probes and cannot open, which is how wgpu looks
    /// for an OpenGL adapter (the command line hides it too).
    fn enabled(&self, metadata: &log::Metadata) -> bool {
        let target = metadata.target();
        metadata.level() <= log::Level::Warn && target.starts_with("wgpu") && !target.starts_with("wgpu_hal::gles::egl")
    }
    fn log(&self, record: &log::Record) {
        if self.enabled(record.metadata()) {
            let line = format!("{} {}: {}", record.level(), record.target(), record.args());
            REPORTED.lock().unwrap_or_else(|e| e.into_inner()).push(line);
        }
    }
    fn flush(&self) {}
}

/// Fail on anything wgpu or the validation layer reported.
pub fn assert_nothing_reported(what: &str) {
    let reported = std::mem::take(&mut *REPORTED.lock().unwrap_or_else(|e| e.into_inner()));
    assert!(
        reported.is_empty(),
        "{what}: wgpu reported under {}=1:\n{}",
        autojoin::gpu::adapter::VALIDATE,
        reported.join("\n")
    );
}

/// The base seed: `AUTOJOIN_TEST_SEED` replays a failure or explores new inputs.
pub fn base_seed() -> u64 {
    std::env::var("AUTOJOIN_TEST_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0x5eed)
}

/// The seed of case `test`, derived from the base seed.
pub fn seed(test: u64) -> u64 {
    base_seed() ^ test.wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// How a failure names its inputs.
pub fn describe_seed(seed: u64) -> String {
    format!("seed {seed}, AUTOJOIN_TEST_SEED={}", base_seed())
}

/// How a buffer starts.
#[derive(Clone, Copy, Debug)]
pub enum Init {
    /// Uniform in [lo, hi), the same values on both backends.
    Random(f32, f32),
    /// An output: NaN on the GPU so unwritten elements show; zero on the CPU.
    Output,
}

/// The native CPU backend's threads in every test: three, so that work splits unevenly over
/// them (results must not depend on how it splits).
pub fn native_threads() -> Arc<autojoin::ops::native::Threads> {
    static THREADS: OnceLock<Arc<autojoin::ops::native::Threads>> = OnceLock::new();
    THREADS.get_or_init(|| autojoin::ops::native::Threads::new(Some(3)).expect("three threads")).clone()
}

/// The native CPU backend.
pub fn native() -> Backend {
    Backend::native(native_threads())
}

/// The same named buffers on the CPU reference, the GPU and the native CPU backend; every op a
/// test runs goes through all three, and each of the two is compared with the reference.
pub struct Pair {
    pub cpu: Backend,
    pub gpu: Backend,
    pub native: Backend,
    names: Vec<&'static str>,
    bufs: Vec<BufId>,
    pub seed: u64,
}

impl Pair {
    /// One f32 buffer per `(name, elements, init)`.
    pub fn new(seed: u64, specs: &[(&'static str, usize, Init)]) -> Pair {
        let typed: Vec<_> = specs.iter().map(|&(name, len, init)| (name, len, init, DType::F32)).collect();
        Pair::typed(seed, &typed)
    }

    /// One buffer per `(name, elements, init, element type)`.
    pub fn typed(seed: u64, specs: &[(&'static str, usize, Init, DType)]) -> Pair {
        let mut cpu = Backend::cpu();
        let mut gpu_backend = Backend::gpu(gpu()).expect("GPU backend");
        let mut native_backend = native();
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut bufs = Vec::new();
        for &(name, len, init, dtype) in specs {
            let c = cpu.alloc(len, dtype, name).unwrap();
            let g = gpu_backend.alloc(len, dtype, name).unwrap();
            let n = native_backend.alloc(len, dtype, name).unwrap();
            assert!(c == g && c == n, "the backends number buffers alike");
            let (host, device) = match init {
                Init::Random(lo, hi) => {
                    let v: Vec<f32> = (0..len).map(|_| rng.random_range(lo..hi)).collect();
                    (v.clone(), v)
                }
                Init::Output => (vec![0.0; len], vec![f32::NAN; len]),
            };
            cpu.write_f32(c, 0, &host).unwrap();
            gpu_backend.write_f32(g, 0, &device).unwrap();
            native_backend.write_f32(n, 0, &device).unwrap();
            bufs.push(c);
        }
        Pair { cpu, gpu: gpu_backend, native: native_backend, names: specs.iter().map(|s| s.0).collect(), bufs, seed }
    }

    /// The buffer called `name`.
    pub fn buf(&self, name: &str) -> BufId {
        let i = self.names.iter().position(|&n| n == name).unwrap_or_else(|| panic!("no test buffer {name:?}"));
        self.bufs[i]
    }

    pub fn view(&self, name: &str) -> View {
        View::whole(self.buf(name))
    }

    pub fn at(&self, name: &str, offset: usize) -> View {
        View::at(self.buf(name), offset)
    }

    /// The three backends, the reference first, for tests that write their own inputs.
    pub fn all_mut(&mut self) -> [&mut Backend; 3] {
        [&mut self.cpu, &mut self.gpu, &mut self.native]
    }

    pub fn run(&self, ops: &[Op]) {
        self.cpu.execute(ops).unwrap_or_else(|e| panic!("cpu ({}): {e}", describe_seed(self.seed)));
        self.gpu.execute(ops).unwrap_or_else(|e| panic!("gpu ({}): {e}", describe_seed(self.seed)));
        self.native.execute(ops).unwrap_or_else(|e| panic!("native ({}): {e}", describe_seed(self.seed)));
        assert_nothing_reported(&describe_seed(self.seed));
    }

    /// Compare buffer `name` on the GPU and on the native backend with the reference over
    /// `range`: no NaN, and ‖actual − cpu‖ / ‖cpu‖ ≤ `tolerance` (absolute when the reference is
    /// all zeros).
    pub fn assert_close(&self, name: &str, range: std::ops::Range<usize>, tolerance: f64, what: &str) {
        let cpu = self.cpu.read_f32(self.buf(name)).unwrap();
        for (backend, under_test) in [("gpu", &self.gpu), ("native", &self.native)] {
            let actual = under_test.read_f32(self.buf(name)).unwrap();
            let what = format!("{what} on {backend} ({})", describe_seed(self.seed));
            assert_close(&cpu[range.clone()], &actual[range.clone()], tolerance, &what);
        }
    }
}

pub fn assert_close(reference: &[f32], actual: &[f32], tolerance: f64, what: &str) {
    assert_eq!(reference.len(), actual.len(), "{what}: lengths differ");
    if let Some(i) = actual.iter().position(|v| !v.is_finite()) {
        panic!("{what}: element {i} is {} (unwritten or overflowed); reference {}", actual[i], reference[i]);
    }
    let diff: f64 = reference.iter().zip(actual).map(|(&r, &a)| ((r - a) as f64).powi(2)).sum::<f64>().sqrt();
    let norm: f64 = reference.iter().map(|&r| (r as f64).powi(2)).sum::<f64>().sqrt();
    let error = if norm > 0.0 { diff / norm } else { diff };
    assert!(error <= tolerance, "{what}: relative error {error:.3e} exceeds {tolerance:.0e}");
}

/// Elementwise ops: ‖gpu−cpu‖/‖cpu‖ ≤ 1e-5.
pub const ELEMENTWISE_TOLERANCE: f64 = 1e-5;
/// Reductions and matrix products (different summation orders): ≤ 1e-4.
pub const REDUCTION_TOLERANCE: f64 = 1e-4;

/// A half holds 11 significant bits: where the backends' f32 results differ in their last bits
/// (another summation order), a store may round the other way, moving that element by up to
/// 2^-11 of itself; ‖gpu−cpu‖/‖cpu‖ ≤ 1e-3 allows that for every element.
pub const HALF_TOLERANCE: f64 = 1e-3;

/// A buffer of halves written from the same inputs on both backends: within
/// [`HALF_TOLERANCE`], and the same halves in at least 99% of elements (rounding flips are
/// rare; a reference that did not round would match almost nowhere).
pub fn assert_same_halves(p: &Pair, name: &str, len: usize, what: &str) {
    p.assert_close(name, 0..len, HALF_TOLERANCE, what);
    let c = p.cpu.read_f32(p.buf(name)).unwrap();
    for (backend, under_test) in [("gpu", &p.gpu), ("native", &p.native)] {
        let g = under_test.read_f32(p.buf(name)).unwrap();
        let same = c[..len].iter().zip(&g[..len]).filter(|(a, b)| a.to_bits() == b.to_bits()).count();
        let seed = describe_seed(p.seed);
        assert!(same * 100 >= len * 99, "{what} on {backend}: only {same} of {len} halves equal ({seed})");
    }
}

/// The CPU reference, the GPU and the native CPU backend, for tests that run the same ops on
/// each.
pub fn backends() -> [Backend; 3] {
    [Backend::cpu(), Backend::gpu(gpu()).unwrap(), native()]
}
