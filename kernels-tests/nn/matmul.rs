use autojoin::ops::Dest;
use autojoin::ops::nn::activation::{Derivative, Kind};
use autojoin::ops::nn::linear::Linear;
use autojoin::ops::nn::matmul::{Layout, Matmul};
use autojoin::ops::nn::tiling::Tiling;
use autojoin::ops::{Backend, DType, View, numeric_gradient};

use crate::harness::{Init, Pair, REDUCTION_TOLERANCE as TOL, assert_same_halves, gpu, halves_here, seed};

/// (m, n, k): degenerate, odd, not multiples of the 8x8 block or the 8x8 workgroup, and k = 1;
/// 4 rows or fewer (4-row blocks by default).
const SHAPES: [(usize, usize, usize); 8] =
    [(1, 1, 1), (13, 17, 19), (67, 33, 129), (130, 7, 3), (5, 200, 1), (64, 64, 64), (3, 37, 11), (4, 130, 9)];

#[test]
fn plain_transposed_and_accumulating_products_match_cpu() {
    // Each shape three times: the default register-blocked tiling, the workgroup-memory one, and
    // 4-row blocks two rows of invocations high (several row groups on the larger shapes).
    let short = Tiling { short: true, ..Tiling::registers(8, 2) };
    let cases =
        SHAPES.iter().enumerate().flat_map(|(t, s)| [(t, s, None), (t, s, Some(Tiling::STAGED)), (t, s, Some(short))]);
    for (t, &(m, n, k), tiling) in cases {
        for variant in 0..4 {
            let r = Init::Random(-1.0, 1.0);
            let p = Pair::new(
                seed(t as u64 * 4 + variant),
                &[
                    ("a", m * k + 1, r),
                    ("b", k * n + 2, r),
                    ("bias", n + 3, r),
                    ("c", (m * (n + 2)) + 4, if variant == 3 { r } else { Init::Output }),
                ],
            );
            let mut op =
                Matmul { c_row: n + 2, tiling, ..Matmul::new(p.at("a", 1), p.at("b", 2), p.at("c", 4), m, n, k) };
            match variant {
                0 => {}
                1 => op.a_layout = Layout::transposed(m), // A stored as [k, m]
                2 => {
                    op.b_layout = Layout::transposed(k); // B stored as [n, k]
                    op.bias = Some(p.at("bias", 3));
                }
                _ => {
                    op.accumulate = true;
                    op.alpha = -0.5;
                }
            }
            p.run(&[op.op()]);
            let c = p.cpu.read_f32(p.buf("c")).unwrap();
            let g = p.gpu.read_f32(p.buf("c")).unwrap();
            // Compare only the written m x n window (row stride n + 2 leaves gaps).
            let pick = |v: &[f32]| {
                (0..m)
                    .flat_map(|i| (0..n).map(move |j| (i, j)))
                    .map(|(i, j)| v[4 + i * (n + 2) + j])
                    .collect::<Vec<_>>()
            };
            crate::harness::assert_close(
                &pick(&c),
                &pick(&g),
                TOL,
                &format!("matmul {m}x{n}x{k} variant {variant} {tiling:?} ({})", crate::harness::describe_seed(p.seed)),
            );
        }
    }
}

#[test]
fn batched_product_matches_cpu() {
    let (b, m, n, k) = (3, 19, 23, 11);
    let r = Init::Random(-1.0, 1.0);
    let p = Pair::new(seed(77), &[("a", b * m * k, r), ("b", b * k * n, r), ("c", b * m * n, Init::Output)]);
    let op = Matmul {
        a_layout: Layout::row_major(k).batched(m * k),
        b_layout: Layout::row_major(n).batched(k * n),
        c_batch: m * n,
        batches: b,
        ..Matmul::new(p.view("a"), p.view("b"), p.view("c"), m, n, k)
    };
    p.run(&[op.op()]);
    p.assert_close("c", 0..b * m * n, TOL, "batched matmul");
}

fn linear_case(batch: usize, inputs: usize, outputs: usize) -> (Pair, Linear) {
    let r = Init::Random(-1.0, 1.0);
    let p = Pair::new(
        seed((batch * 1000 + inputs) as u64),
        &[
            ("x", batch * inputs, r),
            ("weight", outputs * inputs, r),
            ("bias", outputs, r),
            ("y", batch * outputs, Init::Output),
            ("dy", batch * outputs, r),
            ("dx", batch * inputs, Init::Output),
            ("dweight", outputs * inputs, Init::Output),
            ("dbias", outputs, Init::Output),
        ],
    );
    let layer = Linear { batch, inputs, outputs, weight: p.view("weight"), bias: Some(p.view("bias")) };
    (p, layer)
}

#[test]
fn linear_forward_and_backward_match_cpu() {
    // Each shape with its own fused activation (or none): the forward pass applies it, and the
    // three gradients read dy through its derivative at that output.
    let kinds = [None, Some(Kind::Elu), Some(Kind::Relu), Some(Kind::Sigmoid)];
    let shapes = [(1, 1, 1), (7, 33, 5), (129, 50, 10), (16, 1152, 100)];
    for (&(batch, inputs, outputs), activation) in shapes.iter().zip(kinds) {
        let (p, layer) = linear_case(batch, inputs, outputs);
        let through = activation.map(|kind| Derivative { kind, y: p.view("y") });
        let dy = (p.view("dy"), through);
        let mut ops = vec![
            layer.forward_with(p.view("x"), p.view("y"), activation),
            layer.backward_input(dy, p.view("dx"), false),
        ];
        ops.extend(layer.backward_params(
            p.view("x"),
            dy,
            Dest { view: p.view("dweight"), accumulate: false },
            Some(Dest { view: p.view("dbias"), accumulate: false }),
        ));
        p.run(&ops);
        let shape = format!("{batch}x{inputs}->{outputs} {activation:?}");
        p.assert_close("y", 0..batch * outputs, TOL, &format!("linear forward {shape}"));
        p.assert_close("dx", 0..batch * inputs, TOL, &format!("linear dx {shape}"));
        p.assert_close("dweight", 0..outputs * inputs, TOL, &format!("linear dweight {shape}"));
        p.assert_close("dbias", 0..outputs, TOL, &format!("linear dbias {shape}"));
    }
}

/// CPU linear backward against finite differences of L = sum(y * g) (so dL/dy = g).
#[test]
fn linear_backward_matches_finite_differences() {
    let (batch, inputs, outputs) = (3, 4, 2);
    let mut b = Backend::cpu();
    let lens = [
        batch * inputs,
        outputs * inputs,
        outputs,
        batch * outputs,
        batch * outputs,
        batch * inputs,
        outputs * inputs,
        outputs,
    ];
    let ids: Vec<_> = lens.iter().map(|&n| b.alloc(n, DType::F32, "fd").unwrap()).collect();
    let v = |i: usize| View::whole(ids[i]);
    let fill = |n: usize, s: f32| (0..n).map(|i| ((i as f32 + 1.0) * s).sin()).collect::<Vec<f32>>();
    b.write_f32(ids[0], 0, &fill(lens[0], 0.7)).unwrap();
    b.write_f32(ids[1], 0, &fill(lens[1], 1.3)).unwrap();
    b.write_f32(ids[2], 0, &fill(lens[2], 0.4)).unwrap();
    let g = fill(lens[4], 2.1);
    b.write_f32(ids[4], 0, &g).unwrap();
    let layer = Linear { batch, inputs, outputs, weight: v(1), bias: Some(v(2)) };
    let mut ops = vec![layer.backward_input((v(4), None), v(5), false)];
    ops.extend(layer.backward_params(
        v(0),
        (v(4), None),
        Dest { view: v(6), accumulate: false },
        Some(Dest { view: v(7), accumulate: false }),
    ));
    b.execute(&ops).unwrap();
    let loss = |b: &Backend| -> f64 {
        b.execute(&[layer.forward(v(0), v(3))]).unwrap();
        b.read_f32(ids[3]).unwrap().iter().zip(&g).map(|(&y, &g)| (y * g) as f64).sum()
    };
    for (buf, grad_buf) in [(0, 5), (1, 6), (2, 7)] {
        let analytic = b.read_f32(ids[grad_buf]).unwrap();
        let numeric = numeric_gradient(&mut b, ids[buf], 1e-2, &loss).unwrap();
        for (i, (a, n)) in analytic.iter().zip(numeric).enumerate() {
            assert!((n - *a as f64).abs() < 1e-3, "buffer {buf}[{i}]: analytic {a} numeric {n}");
        }
    }
}

/// Under `TilingMode::Auto` a shape's first use times both tilings on scratch buffers (the op's
/// own output keeps its values) and writes the choice to the cache; its second use reads it back.
#[test]
fn auto_tiling_tries_both_variants_once_then_remembers_the_choice() {
    use autojoin::gpu::{Gpu, TilingMode};
    use autojoin::ops::nn::tiling::{self, Chosen};
    let gpu = std::sync::Arc::new(Gpu::new(autojoin::ops::needs::request).unwrap());
    gpu.set_tiling_mode(TilingMode::Auto);
    let mut backend = Backend::gpu(gpu).unwrap();
    let (m, n, k) = (37, 29, 23);
    let mut view = |len: usize, value: f32| {
        let id = backend.alloc(len, DType::F32, "auto tiling").unwrap();
        backend.write_f32(id, 0, &vec![value; len]).unwrap();
        View::whole(id)
    };
    let (a, b, c) = (view(m * k, 0.5), view(k * n, 0.25), view(m * n, 7.0));
    let op = Matmul::new(a, b, c, m, n, k);
    let Backend::Gpu(mem) = &backend else { unreachable!() };
    // A shape no earlier run has cached.
    let shape = format!("kernel test {} {:?}", std::process::id(), std::time::SystemTime::now());
    let compile = |t, scratch: &autojoin::ops::GpuMemory| {
        use autojoin::ops::OpImpl;
        Matmul { tiling: Some(t), ..op.clone() }.compile_gpu(scratch)
    };
    let extents = [(a, m * k), (b, k * n), (c, m * n)];
    let registers = autojoin::ops::nn::tiling::tiling_for(m, n);
    let first = tiling::choose(mem, None, registers, "matmul", shape.clone(), &extents, &compile).unwrap();
    assert_eq!(first.1, Chosen::Trial);
    assert!(first.0 == registers || first.0 == Tiling::STAGED);
    assert!(backend.read_f32(c.buf).unwrap().iter().all(|&v| v == 7.0), "the trial ran on scratch buffers");
    let Backend::Gpu(mem) = &backend else { unreachable!() };
    let second = tiling::choose(mem, None, registers, "matmul", shape.clone(), &extents, &compile).unwrap();
    assert_eq!(second, (first.0, Chosen::Cached));
    // Without HOME or XDG_CACHE_HOME the choice lives in this process only.
    if let Some(path) = tiling::cache_path() {
        let mut entries = tiling::load(&path);
        assert!(entries.keys().any(|k| k.ends_with(&shape)), "the choice is in {}", path.display());
        entries.retain(|k, _| !k.ends_with(&shape));
        tiling::save(&path, &entries);
    }
}

/// A product of halves accumulates in f32 and rounds once: [2048, 1, 1] · [1, 1, 1] is 2050
/// (a half; summed in halves it would be 2048, since 2049 rounds to even), and
/// 1.25 × 1.0029296875 = 1.253662109375 rounds to 1.25390625 (spacing 2^-10 there).
#[test]
fn a_half_matmul_accumulates_in_f32_and_rounds_once_worked_by_hand() {
    if !halves_here("a_half_matmul_accumulates_in_f32_and_rounds_once_worked_by_hand") {
        return;
    }
    for mut backend in [Backend::cpu(), Backend::gpu(gpu()).unwrap()] {
        let a = backend.alloc(4, DType::F16, "a").unwrap();
        let b = backend.alloc(4, DType::F16, "b").unwrap();
        let c = backend.alloc(2, DType::F16, "c").unwrap();
        backend.write_f32(a, 0, &[2048.0, 1.0, 1.0, 1.25]).unwrap();
        backend.write_f32(b, 0, &[1.0, 1.0, 1.0, 1.002_929_7]).unwrap();
        backend.write_f32(c, 0, &[f32::NAN; 2]).unwrap();
        let sum = Matmul::new(View::whole(a), View::whole(b), View::whole(c), 1, 1, 3).op();
        let product = Matmul::new(View::at(a, 3), View::at(b, 3), View::at(c, 1), 1, 1, 1).op();
        backend.execute(&[sum, product]).unwrap();
        assert_eq!(backend.read_f32(c).unwrap(), [2050.0, 1.253_906_2], "{}", backend.name());
    }
}

/// Matmuls on operands and outputs of halves (bias f32, an ELU epilogue, accumulation), on odd
/// shapes and both tilings: GPU = CPU within [`HALF_TOLERANCE`]; outputs start NaN on the GPU.
#[test]
fn half_matmuls_match_the_half_reference() {
    if !halves_here("half_matmuls_match_the_half_reference") {
        return;
    }
    let shapes = [(13, 17, 19), (67, 33, 129), (3, 37, 11), (130, 7, 3)];
    for (t, &(m, n, k)) in shapes.iter().enumerate() {
        for (variant, tiling) in [None, Some(Tiling::STAGED)].into_iter().enumerate() {
            let r = Init::Random(-1.0, 1.0);
            let accumulate = variant == 1;
            let p = Pair::typed(
                seed(900 + t as u64 * 2 + variant as u64),
                &[
                    ("a", m * k + 1, r, DType::F16),
                    ("b", k * n + 2, r, DType::F16),
                    ("bias", n, r, DType::F32),
                    ("c", m * n, if accumulate { r } else { Init::Output }, DType::F16),
                ],
            );
            let op = Matmul {
                bias: Some(p.view("bias")),
                accumulate,
                activation: (!accumulate).then_some(Kind::Elu),
                tiling,
                ..Matmul::new(p.at("a", 1), p.at("b", 2), p.view("c"), m, n, k)
            };
            p.run(&[op.op()]);
            assert_same_halves(&p, "c", m * n, &format!("half matmul {m}x{n}x{k} {tiling:?}"));
        }
    }
}
