//! What the kernels need of a device: storage buffers per shader stage, workgroup storage,
//! invocations per workgroup and the workgroup's size in x, y and z, each the most any kernel
//! variant takes (found in the WGSL by naga, with the `override` values the launchers set). A GPU
//! device is opened asking for those and no more ([`request`]; the sizes of buffers and bindings,
//! which grow with the batch, as large as the adapter offers), so an adapter that offers less is
//! refused before any work, naming the limit, what is needed, by which kernel, and what is
//! offered.

use std::collections::HashMap;
use std::sync::OnceLock;

use naga::{AddressSpace, Expression, Literal, Module};

use super::all_kernels;
use super::nn::activation::Kind;
use super::nn::tiling::{Tiling, tiling_for};
use crate::error::{Error, Result};
use crate::gpu::{Access, Gpu};

/// One limit and the kernel that needs the most of it.
#[derive(Clone, Debug)]
pub struct Need {
    /// wgpu's name of the limit.
    pub limit: &'static str,
    /// What a device offers of it.
    pub offered: fn(&wgpu::Limits) -> u32,
    /// Set it in a request.
    pub require: fn(&mut wgpu::Limits, u32),
    pub needed: u32,
    /// The kernel (`name::entry`) that needs that much.
    pub by: String,
}

/// The values the launchers give each `override` (a name not listed keeps its default).
pub(crate) fn override_values() -> HashMap<&'static str, Vec<f64>> {
    let codes: Vec<f64> =
        [None, Some(Kind::Elu), Some(Kind::Relu), Some(Kind::Sigmoid)].map(|k| Kind::code(k) as f64).to_vec();
    HashMap::from([
        ("WG", vec![super::LINEAR_WG as f64]),
        ("X_DERIVATIVE", codes.clone()),
        ("A_DERIVATIVE", codes),
        ("LOSS_SCALED", vec![0.0, 1.0]),
    ])
}

/// The GEMM tilings: the staged one and the register tilings of small, thin, short and large
/// matrices (the workgroup shapes `tiling_for` picks).
pub(crate) fn tilings() -> Vec<Tiling> {
    let mut all = vec![Tiling::STAGED];
    for (rows, cols) in [(1, 1), (3, 4000), (36, 27), (200, 66), (4096, 4096)] {
        let t = tiling_for(rows, cols);
        if !all.contains(&t) {
            all.push(t);
        }
    }
    all
}

/// Every combination of override values a module is compiled with: the tilings' sets times
/// the others'.
pub(crate) fn override_sets(module: &Module) -> Vec<Vec<(String, f64)>> {
    let names: Vec<&str> = module.overrides.iter().filter_map(|(_, o)| o.name.as_deref()).collect();
    let values = override_values();
    let mut sets: Vec<Vec<(String, f64)>> = vec![Vec::new()];
    if names.contains(&"WG_X") {
        sets = tilings().iter().map(|t| t.overrides().iter().map(|&(n, v)| (n.to_string(), v)).collect()).collect();
    }
    for name in names.iter().filter(|n| values.contains_key(*n)) {
        sets = sets
            .iter()
            .flat_map(|set| values[name].iter().map(move |&v| [set.clone(), vec![(name.to_string(), v)]].concat()))
            .collect();
    }
    sets
}

/// A workgroup dimension: a literal, or an override at `set`'s value (else its default).
fn dimension(module: &Module, expression: naga::Handle<Expression>, set: &[(String, f64)]) -> u32 {
    let literal = |e: &Expression| match e {
        Expression::Literal(Literal::U32(v)) => Some(*v),
        Expression::Literal(Literal::I32(v)) => Some(*v as u32),
        _ => None,
    };
    match &module.global_expressions[expression] {
        Expression::Override(o) => {
            let o = &module.overrides[*o];
            let given = set.iter().find(|(n, _)| Some(n.as_str()) == o.name.as_deref()).map(|(_, v)| *v as u32);
            given.or_else(|| o.init.and_then(|i| literal(&module.global_expressions[i]))).unwrap_or(1)
        }
        e => literal(e).unwrap_or(1),
    }
}

/// The needs of every kernel, each limit with its largest need (computed once per process).
pub fn needs() -> &'static [Need] {
    static NEEDS: OnceLock<Vec<Need>> = OnceLock::new();
    NEEDS.get_or_init(|| {
        // One limit's entry: its name, how to read it and how to ask for it.
        macro_rules! need {
            ($field:ident) => {
                Need {
                    limit: stringify!($field),
                    offered: |l| l.$field,
                    require: |l, v| l.$field = v,
                    needed: 0,
                    by: String::new(),
                }
            };
        }
        let mut most = [
            need!(max_storage_buffers_per_shader_stage),
            need!(max_compute_workgroup_storage_size),
            need!(max_compute_invocations_per_workgroup),
            need!(max_compute_workgroup_size_x),
            need!(max_compute_workgroup_size_y),
            need!(max_compute_workgroup_size_z),
        ];
        for kernel in all_kernels() {
            let name = format!("{}::{}", kernel.name, kernel.entry);
            let module =
                naga::front::wgsl::parse_str(&kernel.source()).expect("every kernel parses (a unit test checks)");
            let storage = kernel.bindings.iter().filter(|b| matches!(b, Access::Read | Access::ReadWrite)).count();
            let mut layouter = naga::proc::Layouter::default();
            layouter.update(module.to_ctx()).expect("every kernel lays out");
            let shared: u32 = module
                .global_variables
                .iter()
                .filter(|(_, v)| v.space == AddressSpace::WorkGroup)
                .map(|(_, v)| layouter[v.ty].size)
                .sum();
            let entry = module.entry_points.iter().find(|e| e.name == kernel.entry).expect("the entry point exists");
            let sizes: Vec<[u32; 3]> = override_sets(&module)
                .iter()
                .map(|set| match entry.workgroup_size_overrides {
                    Some(dims) => {
                        std::array::from_fn(|i| dims[i].map_or(entry.workgroup_size[i], |e| dimension(&module, e, set)))
                    }
                    None => entry.workgroup_size,
                })
                .collect();
            let largest = |f: &dyn Fn(&[u32; 3]) -> u32| sizes.iter().map(f).max().unwrap_or(1);
            let values = [
                storage as u32,
                shared,
                largest(&|d| d.iter().product()),
                largest(&|d| d[0]),
                largest(&|d| d[1]),
                largest(&|d| d[2]),
            ];
            for (need, value) in most.iter_mut().zip(values) {
                if value > need.needed {
                    need.needed = value;
                    need.by = name.clone();
                }
            }
        }
        most.to_vec()
    })
}

/// Refuse `limits` (of the adapter `name`) where they are below what a kernel needs.
fn refuse_short(name: &str, limits: &wgpu::Limits) -> Result<()> {
    for need in needs() {
        let offered = (need.offered)(limits);
        if offered < need.needed {
            return Err(Error::invalid(format!(
                "{name} offers {offered} for the limit {}, and autojoin's kernel {} needs {}",
                need.limit, need.by, need.needed
            )));
        }
    }
    Ok(())
}

/// The limits to open a device with ([`crate::gpu::LimitsRequest`]): exactly what the kernels
/// need of the limits they are measured on, buffers and storage bindings as large as the adapter
/// offers (their sizes grow with the batch; a tensor beyond them is refused naming its layer),
/// and every other limit at wgpu's downlevel value (what every adapter it supports offers, or the
/// adapter's own where lower). A short limit refuses.
pub fn request(name: &str, offered: &wgpu::Limits) -> Result<wgpu::Limits> {
    refuse_short(name, offered)?;
    let mut limits = wgpu::Limits::downlevel_defaults().or_worse_values_from(offered);
    for need in needs() {
        (need.require)(&mut limits, need.needed);
    }
    limits.max_storage_buffer_binding_size = offered.max_storage_buffer_binding_size;
    limits.max_buffer_size = offered.max_buffer_size;
    Ok(limits)
}

/// Refuse a device whose limits are below what a kernel needs (one opened by another request).
pub fn check(gpu: &Gpu) -> Result<()> {
    refuse_short(&gpu.summary.name, gpu.limits())
}
