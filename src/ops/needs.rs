//! What the kernels need of a device beyond what every wgpu adapter offers: storage buffers per
//! shader stage, workgroup storage and invocations per workgroup, each the most any kernel
//! variant takes (found in the WGSL by naga, with the `override` values the launchers set). A GPU
//! backend checks them when it opens, so an adapter that offers less is refused before any work,
//! naming the limit, what is needed, by which kernel, and what is offered.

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
        let need = |limit, offered| Need { limit, offered, needed: 0, by: String::new() };
        let mut most = [
            need("max_storage_buffers_per_shader_stage", |l: &wgpu::Limits| l.max_storage_buffers_per_shader_stage),
            need("max_compute_workgroup_storage_size", |l: &wgpu::Limits| l.max_compute_workgroup_storage_size),
            need("max_compute_invocations_per_workgroup", |l: &wgpu::Limits| l.max_compute_invocations_per_workgroup),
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
            let invocations = override_sets(&module)
                .iter()
                .map(|set| match entry.workgroup_size_overrides {
                    Some(dims) => (0..3)
                        .map(|i| dims[i].map_or(entry.workgroup_size[i], |e| dimension(&module, e, set)))
                        .product(),
                    None => entry.workgroup_size.iter().product(),
                })
                .max()
                .unwrap_or(1);
            for (need, value) in most.iter_mut().zip([storage as u32, shared, invocations]) {
                if value > need.needed {
                    need.needed = value;
                    need.by = name.clone();
                }
            }
        }
        most.to_vec()
    })
}

/// Refuse a device whose limits are below what a kernel needs.
pub fn check(gpu: &Gpu) -> Result<()> {
    for need in needs() {
        let offered = (need.offered)(gpu.limits());
        if offered < need.needed {
            return Err(Error::invalid(format!(
                "{} offers {offered} for the limit {}, and autojoin's kernel {} needs {}",
                gpu.summary.name, need.limit, need.by, need.needed
            )));
        }
    }
    Ok(())
}
