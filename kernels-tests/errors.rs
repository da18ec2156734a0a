//! Bad requests become errors with a message, never panics or silent corruption.

use autojoin::gpu::{Access, Kernel};
use autojoin::ops::elementwise::Elementwise;
use autojoin::ops::{Backend, DType, View};

use crate::harness::gpu;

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
    let err = gpu.dispatch(&autojoin::ops::elementwise::FILL, &[], &[&u], [1, 1, 1]).err().expect("must fail");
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
