//! The GPU runtime: adapter and device, storage buffers, a pipeline cache, dispatch and readback.
//!
//! Nothing here knows about neural networks. A [`Kernel`] names a WGSL entry point and the
//! bindings it expects; [`Gpu::dispatch`] turns a kernel plus buffers into a [`Dispatch`] that can
//! be replayed many times; [`Gpu::run`] records a list of dispatches into one compute pass and
//! submits it once.

pub mod adapter;

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use wgpu::util::DeviceExt;

use crate::error::{Error, Result};
pub use adapter::AdapterSummary;

/// The most workgroups one dispatch dimension may have (WebGPU's minimum guarantee).
pub const MAX_GROUPS_PER_DIM: u32 = 65535;

/// How a kernel uses one binding. Binding `i` of group 0 is `bindings[i]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Access {
    Read,
    ReadWrite,
    /// A uniform parameter struct of this many bytes (checked against the WGSL by naga in the
    /// tests and against the bound buffer at dispatch).
    Uniform(u64),
}

/// A compute entry point and its bindings. `sources` are concatenated in order (shared snippets
/// from `shaders/lib/` first) after a prelude of element types, which is the only
/// preprocessing WGSL gets.
///
/// The prelude declares `alias elemI = f32;` for every binding I. A kernel that declares a
/// storage binding as `array<elemI>` (and converts on load and store: `f32(x[i])`,
/// `x[i] = elemI(v)`) takes a buffer of halves there too: bound to one, the kernel is compiled
/// with `alias elemI = f16;` (see [`Gpu::storage_f16`]). Arithmetic stays f32.
pub struct Kernel {
    pub name: &'static str,
    pub sources: &'static [&'static str],
    pub entry: &'static str,
    pub bindings: &'static [Access],
}

impl Kernel {
    /// The WGSL with every binding's elements f32.
    pub fn source(&self) -> String {
        self.source_with(&[])
    }

    /// The WGSL with binding I's elements f16 where `halves[I]`.
    pub fn source_with(&self, halves: &[bool]) -> String {
        let half = |i: usize| halves.get(i).copied().unwrap_or(false);
        let mut prelude = String::new();
        if halves.iter().any(|&h| h) {
            prelude.push_str("enable f16;\n");
        }
        for i in 0..self.bindings.len() {
            prelude.push_str(&format!("alias elem{i} = {};\n", if half(i) { "f16" } else { "f32" }));
        }
        prelude + &self.sources.concat()
    }

    /// Whether binding `i` is declared with the prelude's element type, so takes halves.
    pub fn takes_halves(&self, i: usize) -> bool {
        let declared = format!("array<elem{i}>");
        self.sources.iter().any(|s| s.contains(&declared))
    }
}

/// A ready-to-record dispatch: pipeline, bound buffers and grid, built once and replayed.
pub struct Dispatch {
    pipeline: Arc<wgpu::ComputePipeline>,
    bind_group: wgpu::BindGroup,
    groups: Grid,
    label: &'static str,
}

/// How many workgroups a dispatch runs: fixed when it is made, or read on the GPU from three
/// u32 in a buffer that earlier work wrote (a pass over a list the GPU compacted).
enum Grid {
    Fixed([u32; 3]),
    Indirect(wgpu::Buffer, u64),
}

impl Dispatch {
    pub fn label(&self) -> &'static str {
        self.label
    }
}

/// Spread `count` workgroups over x, y and z so that no dimension exceeds 65535. Shaders recover
/// the linear workgroup index with `linear_workgroup` from `shaders/lib/index.wgsl` and must
/// ignore indices past their size.
pub fn linear_grid(count: u64) -> Result<[u32; 3]> {
    let max = MAX_GROUPS_PER_DIM as u64;
    if count <= max {
        return Ok([count.max(1) as u32, 1, 1]);
    }
    let y = count.div_ceil(max);
    if y <= max {
        return Ok([max as u32, y as u32, 1]);
    }
    let z = y.div_ceil(max);
    if z > max {
        return Err(Error::invalid(format!("{count} workgroups do not fit one dispatch")));
    }
    Ok([max as u32, max as u32, z as u32])
}

type PipelineKey = (&'static str, &'static str, String);
/// A kernel and which of its bindings hold halves.
type ModuleKey = (&'static str, Vec<bool>);

pub struct Gpu {
    pub summary: AdapterSummary,
    device: wgpu::Device,
    queue: wgpu::Queue,
    limits: wgpu::Limits,
    timestamps: bool,
    modules: Mutex<HashMap<ModuleKey, wgpu::ShaderModule>>,
    pipelines: Mutex<HashMap<PipelineKey, (Arc<wgpu::ComputePipeline>, wgpu::BindGroupLayout)>>,
    uncaptured: Arc<Mutex<Vec<String>>>,
    /// Why the device was lost, once it was.
    lost: Arc<Mutex<Option<String>>>,
    /// Bytes of every storage buffer created so far (buffers are kept for a session's life, so
    /// the difference across building one is its footprint).
    storage_bytes: std::sync::atomic::AtomicU64,
    tiling: Mutex<TilingMode>,
    /// Whether the device was opened with `SHADER_F16` (buffers of halves need it).
    f16: bool,
    /// The storage buffers that hold halves ([`Gpu::storage_f16`]).
    halves: Mutex<std::collections::HashSet<wgpu::Buffer>>,
    /// See [`Gpu::memory_budget`].
    budget: Option<(u64, &'static str)>,
}

/// The environment variable that tells autojoin how much memory it may use on the adapter.
pub const MEMORY_VARIABLE: &str = "AUTOJOIN_GPU_MEMORY_MIB";

/// `AUTOJOIN_GPU_MEMORY_MIB` as a number of MiB; unset or empty is `None`, anything else but a
/// whole number is refused rather than ignored (an ignored budget is no budget).
fn memory_variable() -> Result<Option<u64>> {
    match std::env::var(MEMORY_VARIABLE) {
        Ok(v) if !v.trim().is_empty() => v.trim().parse().map(Some).map_err(|_| {
            Error::setting(
                MEMORY_VARIABLE,
                format!("{MEMORY_VARIABLE}={v:?}: give the memory autojoin may use as a whole number of MiB"),
            )
        }),
        _ => Ok(None),
    }
}

/// How GEMM kernels are laid out where an op does not say: always register-blocked, always
/// staged through workgroup memory, or per kernel shape by a timed trial (cached on disk).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TilingMode {
    Registers,
    Staged,
    Auto,
}

/// The mode devices opened from now on start with (`--tiling`); `None`: `Auto` on GPUs,
/// `Registers` on CPU drivers such as lavapipe, where it is the faster (measured) and a trial
/// of every shape would only cost time.
static DEFAULT_TILING: Mutex<Option<TilingMode>> = Mutex::new(None);

pub fn set_default_tiling(mode: Option<TilingMode>) {
    *DEFAULT_TILING.lock().unwrap() = mode;
}

/// `AUTOJOIN_LIMITS=downlevel` treats every adapter as offering only wgpu's downlevel limits
/// (what the weakest adapters promise): a test of what they can run.
pub const LIMITS_VARIABLE: &str = "AUTOJOIN_LIMITS";

/// What a device is opened with: given the adapter's name and the limits it offers, the limits
/// to ask for, or a refusal naming the limit that falls short. The layers above know what their
/// kernels need (`ops::needs::request`); this one only opens what they ask for.
pub type LimitsRequest = fn(adapter: &str, offered: &wgpu::Limits) -> Result<wgpu::Limits>;

/// The GEMM layout a device on this adapter starts with: `--tiling` where given, else
/// register-blocked on a CPU driver (fastest on lavapipe) and timed per shape on a GPU.
pub fn default_tiling(adapter: &AdapterSummary) -> TilingMode {
    let cpu_driver = adapter.device_type == "Cpu";
    DEFAULT_TILING.lock().unwrap().unwrap_or(if cpu_driver { TilingMode::Registers } else { TilingMode::Auto })
}

impl Gpu {
    /// Open the adapter [`adapter::choose`] picks, with the limits `request` asks for.
    pub fn new(request: LimitsRequest) -> Result<Gpu> {
        let instance = adapter::instance()?;
        let adapters = adapter::enumerate(&instance);
        let index = adapter::choose(&adapters)?;
        Gpu::open(adapters.into_iter().nth(index).expect("chosen index is valid"), request)
    }

    /// Open a device on `adapter` with the limits `request` asks for of those the adapter
    /// offers, and timestamp queries and half precision where available.
    pub fn open(adapter: wgpu::Adapter, request: LimitsRequest) -> Result<Gpu> {
        let summary = AdapterSummary::of(&adapter);
        // AUTOJOIN_LIMITS=downlevel: what the weakest adapters promise, to see what is refused.
        let offered = match std::env::var(LIMITS_VARIABLE).as_deref() {
            Ok("downlevel") => wgpu::Limits::downlevel_defaults(),
            Ok("") | Err(_) => adapter.limits(),
            Ok(other) => {
                return Err(Error::setting(
                    LIMITS_VARIABLE,
                    format!("{LIMITS_VARIABLE}={other:?}: the one value it takes is `downlevel`"),
                ));
            }
        };
        let limits = request(&summary.name, &offered)?;
        let timestamps = adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY);
        let f16 = summary.f16;
        let features = adapter.features() & (wgpu::Features::TIMESTAMP_QUERY | wgpu::Features::SHADER_F16);
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("autojoin"),
            required_features: features,
            required_limits: limits.clone(),
            memory_hints: wgpu::MemoryHints::Performance,
            ..Default::default()
        }))
        .map_err(|e| Error::NoAdapter(format!("could not open {}: {e}", summary.name)))?;
        let uncaptured = Arc::new(Mutex::new(Vec::new()));
        let sink = uncaptured.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            sink.lock().unwrap().push(e.to_string());
        }));
        // A lost device (driver reset, GPU removed) surfaces at the next check as an error.
        let lost = Arc::new(Mutex::new(None));
        let lost_sink = lost.clone();
        device.set_device_lost_callback(move |reason, message| {
            if reason != wgpu::DeviceLostReason::Destroyed {
                *lost_sink.lock().unwrap() = Some(format!("the GPU device was lost ({reason:?}): {message}"));
            }
        });
        let budget = match memory_variable()? {
            Some(mib) => Some((mib << 20, MEMORY_VARIABLE)),
            None if summary.device_type == "Cpu" => crate::host::available_memory()
                .map(|b| (b, "the host memory free (a CPU driver's buffers are host memory)")),
            None => None,
        };
        Ok(Gpu {
            device,
            queue,
            limits,
            timestamps,
            modules: Mutex::new(HashMap::new()),
            pipelines: Mutex::new(HashMap::new()),
            tiling: Mutex::new(default_tiling(&summary)),
            summary,
            uncaptured,
            lost,
            storage_bytes: std::sync::atomic::AtomicU64::new(0),
            f16,
            halves: Mutex::new(std::collections::HashSet::new()),
            budget,
        })
    }

    /// The memory autojoin may use on this device, and where that figure comes from:
    /// `AUTOJOIN_GPU_MEMORY_MIB` where set, else for a CPU driver (lavapipe), whose buffers are
    /// host memory, what the host could give when the device opened; `None` for a GPU, whose
    /// memory wgpu does not report (an allocation beyond it fails as an out-of-memory error).
    pub fn memory_budget(&self) -> Option<(u64, &'static str)> {
        self.budget
    }

    /// Whether kernels may read and write half-precision storage here (`SHADER_F16`).
    pub fn has_f16(&self) -> bool {
        self.f16
    }

    /// How this device lays out GEMM kernels (see [`TilingMode`]).
    pub fn tiling_mode(&self) -> TilingMode {
        *self.tiling.lock().unwrap()
    }

    pub fn set_tiling_mode(&self, mode: TilingMode) {
        *self.tiling.lock().unwrap() = mode;
    }

    /// Take `bytes` of released scratch buffers off [`Gpu::storage_bytes`].
    pub fn forget_storage(&self, bytes: u64) {
        self.storage_bytes.fetch_sub(bytes, std::sync::atomic::Ordering::Relaxed);
    }

    /// Bytes of storage buffers created so far on this device.
    pub fn storage_bytes(&self) -> u64 {
        self.storage_bytes.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The limits the device was opened with (what was asked for, not all the adapter offers).
    pub fn limits(&self) -> &wgpu::Limits {
        &self.limits
    }

    /// Turn the first error wgpu reported outside an error scope into a Rust error.
    pub fn check(&self) -> Result<()> {
        if let Some(why) = self.lost.lock().unwrap().clone() {
            return Err(Error::DeviceLost(why));
        }
        let mut errors = self.uncaptured.lock().unwrap();
        if errors.is_empty() {
            return Ok(());
        }
        let all = errors.drain(..).collect::<Vec<_>>().join("\n");
        Err(Error::Gpu(all))
    }

    /// Run `f` inside validation and out-of-memory error scopes and report what they caught.
    fn scoped<T>(&self, what: &str, f: impl FnOnce() -> T) -> Result<T> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let value = f();
        let validation = pollster::block_on(validation.pop());
        let oom = pollster::block_on(oom.pop());
        match (validation, oom) {
            (Some(e), _) => Err(Error::Gpu(format!("{what}: {e}"))),
            (None, Some(e)) => Err(Error::out_of_memory(
                format!(
                    "{what}: {e} ({:.0} MiB of storage allocated before it): use a smaller --batch-size, or set \
                 {MEMORY_VARIABLE} to the adapter's memory so that autojoin refuses too large a network before \
                 allocating it",
                    self.storage_bytes() as f64 / (1u64 << 20) as f64
                ),
                None,
            )),
            (None, None) => Ok(value),
        }
    }

    fn check_size(&self, bytes: u64, what: &str) -> Result<()> {
        if bytes > self.limits.max_buffer_size || bytes > self.limits.max_storage_buffer_binding_size {
            let message = format!(
                "{what} needs {bytes} bytes; {} allows at most {} per buffer and {} per binding",
                self.summary.name, self.limits.max_buffer_size, self.limits.max_storage_buffer_binding_size
            );
            return Err(Error::out_of_memory(message, None));
        }
        Ok(())
    }

    /// A storage buffer of `bytes` bytes (rounded up to 4), zero-filled.
    pub fn storage(&self, bytes: u64, label: &str) -> Result<wgpu::Buffer> {
        let size = bytes.max(4).next_multiple_of(4);
        self.check_size(size, label)?;
        self.storage_bytes.fetch_add(size, std::sync::atomic::Ordering::Relaxed);
        self.scoped(label, || {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage: wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::INDIRECT
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        })
    }

    /// A zero-filled storage buffer of `elements` halves; kernels bound to it are compiled with
    /// f16 elements there (see [`Kernel`]).
    pub fn storage_f16(&self, elements: u64, label: &str) -> Result<wgpu::Buffer> {
        if !self.f16 {
            return Err(Error::invalid(format!(
                "{label}: half-precision storage needs the SHADER_F16 feature, which {} does not offer",
                self.summary.name
            )));
        }
        let buffer = self.storage(elements * 2, label)?;
        self.halves.lock().unwrap().insert(buffer.clone());
        Ok(buffer)
    }

    /// Whether `buffer` holds halves.
    pub fn holds_halves(&self, buffer: &wgpu::Buffer) -> bool {
        self.halves.lock().unwrap().contains(buffer)
    }

    /// Forget buffers of halves their owner is dropping (the set's handles would otherwise
    /// keep their memory).
    pub fn forget_halves<'a>(&self, buffers: impl Iterator<Item = &'a wgpu::Buffer>) {
        let mut halves = self.halves.lock().unwrap();
        for b in buffers {
            halves.remove(b);
        }
    }

    /// A uniform buffer holding one parameter struct.
    pub fn uniform<T: bytemuck::Pod>(&self, params: &T, label: &str) -> wgpu::Buffer {
        self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: bytemuck::bytes_of(params),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        })
    }

    /// Queue a host-to-device copy; it lands before the next submitted work runs.
    pub fn write<T: bytemuck::Pod>(&self, buffer: &wgpu::Buffer, offset_bytes: u64, data: &[T]) {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        if bytes.len().is_multiple_of(4) {
            self.queue.write_buffer(buffer, offset_bytes, bytes);
        } else {
            let mut padded = bytes.to_vec();
            padded.resize(bytes.len().next_multiple_of(4), 0);
            self.queue.write_buffer(buffer, offset_bytes, &padded);
        }
    }

    /// Read `count` elements of `T` from the start of `buffer` (waits for all queued work).
    pub fn read<T: bytemuck::Pod>(&self, buffer: &wgpu::Buffer, count: usize) -> Result<Vec<T>> {
        let bytes = (count * std::mem::size_of::<T>()) as u64;
        let size = bytes.next_multiple_of(4).max(4);
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = self.device.create_command_encoder(&Default::default());
        encoder.copy_buffer_to_buffer(buffer, 0, &staging, 0, size);
        self.queue.submit([encoder.finish()]);
        let slice = staging.slice(..);
        let (sender, receiver) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = sender.send(r);
        });
        self.wait()?;
        receiver
            .recv()
            .map_err(|e| Error::Gpu(format!("readback: {e}")))?
            .map_err(|e| Error::Gpu(format!("readback: {e}")))?;
        let view = slice.get_mapped_range().map_err(|e| Error::Gpu(format!("readback: {e}")))?;
        let data = bytemuck::cast_slice::<u8, T>(&view[..bytes as usize]).to_vec();
        drop(view);
        staging.unmap();
        Ok(data)
    }

    /// Block until the queue is idle, then report any error wgpu raised meanwhile.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::Gpu(format!("waiting for the GPU: {e}")))?;
        self.check()
    }

    /// The pipeline for `kernel` specialised by `overrides`, compiled once per process.
    fn pipeline(
        &self,
        kernel: &Kernel,
        overrides: &[(&str, f64)],
        halves: &[bool],
    ) -> Result<(Arc<wgpu::ComputePipeline>, wgpu::BindGroupLayout)> {
        let key: PipelineKey = (kernel.name, kernel.entry, format!("{overrides:?} {halves:?}"));
        if let Some((p, l)) = self.pipelines.lock().unwrap().get(&key) {
            return Ok((p.clone(), l.clone()));
        }
        let module = {
            let mut modules = self.modules.lock().unwrap();
            let module_key = (kernel.name, halves.to_vec());
            match modules.get(&module_key) {
                Some(m) => m.clone(),
                None => {
                    let m = self.scoped(&format!("compiling shader {}", kernel.name), || {
                        self.device.create_shader_module(wgpu::ShaderModuleDescriptor {
                            label: Some(kernel.name),
                            source: wgpu::ShaderSource::Wgsl(kernel.source_with(halves).into()),
                        })
                    })?;
                    modules.insert(module_key, m.clone());
                    m
                }
            }
        };
        let entries: Vec<wgpu::BindGroupLayoutEntry> = kernel
            .bindings
            .iter()
            .enumerate()
            .map(|(i, access)| wgpu::BindGroupLayoutEntry {
                binding: i as u32,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: match access {
                        Access::Read => wgpu::BufferBindingType::Storage { read_only: true },
                        Access::ReadWrite => wgpu::BufferBindingType::Storage { read_only: false },
                        Access::Uniform(_) => wgpu::BufferBindingType::Uniform,
                    },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            })
            .collect();
        let what = format!("building pipeline {}::{}", kernel.name, kernel.entry);
        let (pipeline, layout) = self.scoped(&what, || {
            let layout = self.device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some(kernel.name),
                entries: &entries,
            });
            let pipeline_layout = self.device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(kernel.name),
                bind_group_layouts: &[Some(&layout)],
                immediate_size: 0,
            });
            let pipeline = self.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(kernel.entry),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some(kernel.entry),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: overrides,
                    zero_initialize_workgroup_memory: false,
                },
                cache: None,
            });
            (Arc::new(pipeline), layout)
        })?;
        self.pipelines.lock().unwrap().insert(key, (pipeline.clone(), layout.clone()));
        Ok((pipeline, layout))
    }

    /// Bind `buffers` (in binding order) to `kernel` and fix its grid.
    pub fn dispatch(
        &self,
        kernel: &Kernel,
        overrides: &[(&str, f64)],
        buffers: &[&wgpu::Buffer],
        groups: [u32; 3],
    ) -> Result<Dispatch> {
        if buffers.len() != kernel.bindings.len() {
            return Err(Error::invalid(format!(
                "kernel {}::{} takes {} buffers, got {}",
                kernel.name,
                kernel.entry,
                kernel.bindings.len(),
                buffers.len()
            )));
        }
        for (i, (access, buffer)) in kernel.bindings.iter().zip(buffers).enumerate() {
            if let Access::Uniform(size) = *access
                && buffer.size() != size
            {
                return Err(Error::invalid(format!(
                    "kernel {}::{} binding {i}: a {}-byte parameter buffer for a {size}-byte struct",
                    kernel.name,
                    kernel.entry,
                    buffer.size()
                )));
            }
        }
        if let Some(g) = groups.iter().find(|&&g| g > MAX_GROUPS_PER_DIM) {
            return Err(Error::invalid(format!("{}: {g} workgroups in one dimension", kernel.entry)));
        }
        let halves: Vec<bool> = buffers.iter().map(|b| self.holds_halves(b)).collect();
        if let Some(i) = (0..halves.len()).find(|&i| halves[i] && !kernel.takes_halves(i)) {
            return Err(Error::invalid(format!(
                "kernel {}::{} reads binding {i} as f32 but was given a buffer of halves \
                 (a kernel takes halves where its WGSL declares the binding array<elem{i}>)",
                kernel.name, kernel.entry
            )));
        }
        let (pipeline, layout) = self.pipeline(kernel, overrides, &halves)?;
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
            .collect();
        let bind_group = self.scoped(&format!("binding buffers of {}", kernel.entry), || {
            self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(kernel.entry),
                layout: &layout,
                entries: &entries,
            })
        })?;
        Ok(Dispatch { pipeline, bind_group, groups: Grid::Fixed(groups), label: kernel.entry })
    }

    /// As [`Gpu::dispatch`], with the grid read at run time from `args` at byte `offset`
    /// (x, y, z as u32, each within the device's limit, written by earlier work).
    pub fn dispatch_indirect(
        &self,
        kernel: &Kernel,
        overrides: &[(&str, f64)],
        buffers: &[&wgpu::Buffer],
        args: &wgpu::Buffer,
        offset: u64,
    ) -> Result<Dispatch> {
        let fixed = self.dispatch(kernel, overrides, buffers, [0, 0, 0])?;
        Ok(Dispatch { groups: Grid::Indirect(args.clone(), offset), ..fixed })
    }

    fn record(pass: &mut wgpu::ComputePass<'_>, dispatches: &[&Dispatch]) {
        for d in dispatches {
            pass.set_pipeline(&d.pipeline);
            pass.set_bind_group(0, &d.bind_group, &[]);
            match &d.groups {
                Grid::Fixed([x, y, z]) => pass.dispatch_workgroups(*x, *y, *z),
                Grid::Indirect(args, offset) => pass.dispatch_workgroups_indirect(args, *offset),
            }
        }
    }

    /// Record `dispatches` into one compute pass and submit them (does not wait).
    pub fn run(&self, dispatches: &[&Dispatch]) {
        let mut encoder = self.device.create_command_encoder(&Default::default());
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            Self::record(&mut pass, dispatches);
        }
        self.queue.submit([encoder.finish()]);
    }

    /// Seconds each of `reps` submissions of `dispatches` took on the GPU, from timestamp queries
    /// where the adapter has them and from wall time around a wait otherwise.
    pub fn time(&self, dispatches: &[&Dispatch], reps: usize) -> Result<Vec<f64>> {
        let mut seconds = Vec::with_capacity(reps);
        if !self.timestamps {
            for _ in 0..reps {
                let start = std::time::Instant::now();
                self.run(dispatches);
                self.wait()?;
                seconds.push(start.elapsed().as_secs_f64());
            }
            return Ok(seconds);
        }
        let queries = self.device.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("timing"),
            ty: wgpu::QueryType::Timestamp,
            count: 2,
        });
        let resolved = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("timing"),
            size: 16,
            usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let period = self.queue.get_timestamp_period() as f64;
        for _ in 0..reps {
            let mut encoder = self.device.create_command_encoder(&Default::default());
            {
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("timed"),
                    timestamp_writes: Some(wgpu::ComputePassTimestampWrites {
                        query_set: &queries,
                        beginning_of_pass_write_index: Some(0),
                        end_of_pass_write_index: Some(1),
                    }),
                });
                Self::record(&mut pass, dispatches);
            }
            encoder.resolve_query_set(&queries, 0..2, &resolved, 0);
            self.queue.submit([encoder.finish()]);
            let ticks: Vec<u64> = self.read(&resolved, 2)?;
            seconds.push(ticks[1].saturating_sub(ticks[0]) as f64 * period * 1e-9);
        }
        Ok(seconds)
    }
}

/// The median of a non-empty sample.
pub fn median(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}
