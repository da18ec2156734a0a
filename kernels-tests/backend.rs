//! Bad requests become errors with a message, never panics or silent corruption.

use autojoin::gpu::{Access, Kernel};
use autojoin::ops::nn::elementwise::Elementwise;
use autojoin::ops::{Backend, DType, View};

use crate::harness::{gpu, halves_here};

#[test]
fn a_view_past_its_buffer_is_refused_on_both_backends() {
    for mut backend in [Backend::cpu(), Backend::gpu(gpu()).unwrap()] {
        let id = backend.alloc(10, DType::F32, "small").unwrap();
        let err = backend.compile(&[Elementwise::fill(View::at(id, 5), 6, 0.0)]).err().expect("must fail");
        assert!(err.to_string().contains("offset 5"), "{err}");
        assert!(backend.write_f32(id, 8, &[1.0; 3]).is_err());
        assert!(backend.read_u32(id).is_err(), "reading f32 data as u32");
    }
}

#[test]
fn a_buffer_over_the_binding_limit_is_an_error() {
    let gpu = gpu();
    let too_big = gpu.limits().max_storage_buffer_binding_size + 4;
    let err = gpu.storage(too_big, "huge").expect_err("must fail");
    assert!(err.to_string().contains("huge"), "{err}");
}

#[test]
fn broken_wgsl_is_reported_with_the_kernel_name() {
    static BROKEN: Kernel = Kernel {
        name: "broken_test_kernel",
        sources: &["fn oops( {"],
        entry: "main",
        bindings: &[Access::Uniform(16)],
    };
    let gpu = gpu();
    let u = gpu.uniform(&[0u32; 4], "u");
    let err = gpu.dispatch(&BROKEN, &[], &[&u], [1, 1, 1]).err().expect("must fail");
    assert!(err.to_string().contains("broken_test_kernel"), "{err}");
}

#[test]
fn wrong_binding_count_is_an_error() {
    let gpu = gpu();
    let u = gpu.uniform(&[0u32; 8], "u");
    let err = gpu.dispatch(&autojoin::ops::nn::elementwise::FILL, &[], &[&u], [1, 1, 1]).err().expect("must fail");
    assert!(err.to_string().contains("takes 4 buffers"), "{err}");
}

#[test]
fn a_freed_buffer_is_refused() {
    for mut backend in [Backend::cpu(), Backend::gpu(gpu()).unwrap()] {
        let id = backend.alloc(10, DType::F32, "short-lived").unwrap();
        backend.execute(&[Elementwise::fill(View::whole(id), 10, 1.0)]).unwrap();
        backend.free(id);
        assert_eq!(backend.len(id), 0);
        assert!(backend.compile(&[Elementwise::fill(View::whole(id), 10, 1.0)]).is_err(), "{}", backend.name());
    }
}

#[test]
fn host_writes_round_to_the_nearest_half_on_both_backends() {
    if !halves_here("host_writes_round_to_the_nearest_half_on_both_backends") {
        return;
    }
    for mut backend in [Backend::cpu(), Backend::gpu(gpu()).unwrap()] {
        let id = backend.alloc(6, DType::F16, "halves").unwrap();
        // 1/3 -> 0.333251953125 (nearest of 11 bits); 65504 is the largest half, 70000
        // overflows; 1e-8 is under half the least subnormal (2^-24).
        backend.write_f32(id, 0, &[1.0 / 3.0, 65504.0, 70000.0, 1e-8, -2.5, 6e-8]).unwrap();
        let read = backend.read_f32(id).unwrap();
        assert_eq!(read, [0.333_251_95, 65504.0, f32::INFINITY, 0.0, -2.5, 2f32.powi(-24)], "{}", backend.name());
        // The GPU copies whole 4-byte words: a write must start on an even element.
        assert!(backend.write_f32(id, 1, &[1.0]).is_err());
    }
}

/// Dropping a backend forgets its buffers of halves, so that their memory goes with them.
#[test]
fn a_dropped_backend_forgets_its_halves() {
    if !halves_here("a_dropped_backend_forgets_its_halves") {
        return;
    }
    let device = gpu();
    let mut backend = Backend::gpu(device.clone()).unwrap();
    let id = backend.alloc(7, DType::F16, "halves").unwrap();
    let Backend::Gpu(memory) = &backend else { unreachable!("a GPU backend") };
    let handle = memory.buffer(id).clone();
    assert!(device.holds_halves(&handle));
    drop(backend);
    assert!(!device.holds_halves(&handle), "the dropped backend's halves are still held");
}
