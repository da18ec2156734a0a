use autojoin::ops::nn::activation::{Derivative, Kind};
use autojoin::ops::nn::conv::{ConvGeom, ConvInput, ConvOp, Pass};
use autojoin::ops::nn::reduce::SumAxis;
use autojoin::ops::nn::tiling::Tiling;
use autojoin::ops::{Backend, DType, Op, View, numeric_gradient};

use crate::harness::{
    Init, Pair, REDUCTION_TOLERANCE, REDUCTION_TOLERANCE as TOL, assert_same_halves, halves_here, seed,
};

/// Odd, non-square, asymmetric, strided and degenerate geometries, and two transposed ones
/// shaped like the decoder's.
fn geometries() -> Vec<(&'static str, ConvGeom)> {
    vec![
        ("3x3 s1 same", ConvGeom::conv(2, 3, 11, 13, 5, [3, 3], 1, [1, 1, 1, 1]).unwrap()),
        ("5x5 s2 pilotnet-like", ConvGeom::conv(3, 4, 15, 20, 7, [5, 5], 2, [0; 4]).unwrap()),
        ("3x2 s3 asymmetric pad", ConvGeom::conv(1, 2, 9, 10, 3, [3, 2], 3, [2, 0, 1, 1]).unwrap()),
        ("1x1 s2 (taps miss phases)", ConvGeom::conv(2, 1, 5, 5, 1, [1, 1], 2, [0; 4]).unwrap()),
        ("long reduction, split", ConvGeom::conv(8, 3, 40, 60, 6, [5, 5], 2, [0; 4]).unwrap()),
        ("many channels", ConvGeom::conv(2, 17, 6, 9, 70, [3, 3], 1, [0; 4]).unwrap()),
        ("transposed p(1,0)", ConvGeom::transposed(2, 6, 5, 7, 4, [3, 3], 2, [1, 0], [0, 0]).unwrap()),
        ("transposed output pad", ConvGeom::transposed(2, 8, 9, 13, 3, [3, 3], 2, [1, 0], [1, 1]).unwrap()),
    ]
}

#[test]
fn transposed_geometry_matches_pytorch_output_sizes() {
    // ConvTranspose2d 16->8 k3 s2 p(1,0) on 17x49 gives 33x99; 8->3 with output_padding 1 on
    // 33x99 gives 66x200 (docs/method.md, Models: the decoder).
    let g = ConvGeom::transposed(1, 16, 17, 49, 8, [3, 3], 2, [1, 0], [0, 0]).unwrap();
    assert_eq!((g.ci, g.h, g.w, g.co, g.oh, g.ow), (8, 33, 99, 16, 17, 49));
    let g = ConvGeom::transposed(1, 8, 33, 99, 3, [3, 3], 2, [1, 0], [1, 1]).unwrap();
    assert_eq!((g.h, g.w), (66, 200));
    assert!(ConvGeom::conv(1, 1, 2, 2, 1, [3, 3], 1, [0; 4]).is_err());
    assert!(ConvGeom::transposed(1, 1, 2, 2, 1, [3, 3], 2, [0, 0], [2, 0]).is_err());
}

#[test]
fn all_three_passes_match_cpu() {
    for (t, (name, g)) in geometries().into_iter().enumerate() {
        for accumulate in [false, true] {
            let r = Init::Random(-1.0, 1.0);
            let out = if accumulate { r } else { Init::Output };
            let p = Pair::new(
                seed(t as u64 * 2 + accumulate as u64),
                &[
                    ("x", g.x_len() + 1, r),           // read at offset 1
                    ("weight", g.weight_len() + 2, r), // read at offset 2
                    ("bias", g.co.max(g.ci), r),
                    ("y", g.y_len(), out),
                    ("dy", g.y_len(), r),
                    ("dx", g.x_len(), out),
                    ("dweight", g.weight_len(), out),
                ],
            );
            let (x, w) = (p.at("x", 1), p.at("weight", 2));
            // Accumulating passes on the workgroup-memory tiling, the others on the register one.
            let tiling = accumulate.then_some(Tiling::STAGED);
            let pass =
                |pass| Op::Conv(ConvOp { geom: g, pass, accumulate, activation: None, tiling, derivative: None });
            p.run(&[
                pass(Pass::Forward { x, weight: w, bias: Some(p.view("bias")), y: p.view("y") }),
                pass(Pass::BackwardInput { dy: p.view("dy"), weight: w, bias: None, dx: p.view("dx") }),
                pass(Pass::BackwardWeight { x, dy: p.view("dy"), dweight: p.view("dweight") }),
            ]);
            let what = |pass: &str| format!("{name} {pass} accumulate={accumulate} {tiling:?}");
            p.assert_close("y", 0..g.y_len(), TOL, &what("forward"));
            p.assert_close("dx", 0..g.x_len(), TOL, &what("input gradient"));
            p.assert_close("dweight", 0..g.weight_len(), TOL, &what("weight gradient"));
        }
    }
}

/// Every pass with a data input read through an activation's derivative (a fused activation's
/// backward pass), for each kind and on both tilings, and a channel bias gradient read the same
/// way: GPU = CPU.
#[test]
fn passes_reading_an_input_through_a_derivative_match_cpu() {
    let kinds = [Kind::Elu, Kind::Relu, Kind::Sigmoid];
    for (t, (name, g)) in geometries().into_iter().enumerate().filter(|(t, _)| [1, 2, 4, 6].contains(t)) {
        for (k, kind) in kinds.into_iter().enumerate() {
            let r = Init::Random(-1.0, 1.0);
            let p = Pair::new(
                seed(700 + t as u64 * 3 + k as u64),
                &[
                    ("x", g.x_len(), r),
                    ("x_act", g.x_len() + 2, Init::Random(-0.9, 1.0)), // read at offset 2
                    ("weight", g.weight_len(), r),
                    ("dy", g.y_len(), r),
                    ("dy_act", g.y_len(), Init::Random(-0.9, 1.0)),
                    ("y", g.y_len(), Init::Output),
                    ("dx", g.x_len(), Init::Output),
                    ("dweight_x", g.weight_len(), Init::Output),
                    ("dweight_dy", g.weight_len(), Init::Output),
                    ("dbias", g.co, Init::Output),
                ],
            );
            let tiling = (k == 1).then_some(Tiling::STAGED);
            let (x, dy, w) = (p.view("x"), p.view("dy"), p.view("weight"));
            let on_x = Some((ConvInput::X, Derivative { kind, y: p.at("x_act", 2) }));
            let on_dy = Some((ConvInput::Dy, Derivative { kind, y: p.view("dy_act") }));
            let op = |pass, derivative| {
                Op::Conv(ConvOp { geom: g, pass, accumulate: false, activation: None, tiling, derivative })
            };
            let bias = SumAxis {
                x: dy,
                out: p.view("dbias"),
                outer: g.n,
                mid: g.co,
                inner: g.oh * g.ow,
                scale: 1.0,
                accumulate: false,
                derivative: on_dy.map(|(_, d)| d),
            };
            p.run(&[
                op(Pass::Forward { x, weight: w, bias: None, y: p.view("y") }, on_x),
                op(Pass::BackwardInput { dy, weight: w, bias: None, dx: p.view("dx") }, on_dy),
                op(Pass::BackwardWeight { x, dy, dweight: p.view("dweight_x") }, on_x),
                op(Pass::BackwardWeight { x, dy, dweight: p.view("dweight_dy") }, on_dy),
                Op::SumAxis(bias),
            ]);
            let what = |pass: &str| format!("{name} {pass} through {kind:?} {tiling:?}");
            p.assert_close("y", 0..g.y_len(), TOL, &what("forward (x)"));
            p.assert_close("dx", 0..g.x_len(), TOL, &what("input gradient (dy)"));
            p.assert_close("dweight_x", 0..g.weight_len(), TOL, &what("weight gradient (x)"));
            p.assert_close("dweight_dy", 0..g.weight_len(), TOL, &what("weight gradient (dy)"));
            p.assert_close("dbias", 0..g.co, TOL, &what("bias gradient (dy)"));
        }
    }
}

/// By hand: dy = [2, 2, 2] read through ELU's derivative at y = [-0.5, 1, 0] is [1, 2, 2], so
/// its sum is 5 (a derivative that were ignored would give 6, one taken at the input 4.21).
#[test]
fn a_sum_through_the_elu_derivative_matches_a_hand_computed_value() {
    for mut backend in [Backend::cpu(), Backend::gpu(crate::harness::gpu()).unwrap()] {
        let mut buffer = |values: &[f32]| {
            let id = backend.alloc(values.len(), DType::F32, "hand case").unwrap();
            backend.write_f32(id, 0, values).unwrap();
            View::whole(id)
        };
        let (dy, y, out) = (buffer(&[2.0; 3]), buffer(&[-0.5, 1.0, 0.0]), buffer(&[f32::NAN]));
        let sum = SumAxis {
            x: dy,
            out,
            outer: 1,
            mid: 1,
            inner: 3,
            scale: 1.0,
            accumulate: false,
            derivative: Some(Derivative { kind: Kind::Elu, y }),
        };
        backend.execute(&[Op::SumAxis(sum)]).unwrap();
        let got = backend.read_f32(out.buf).unwrap()[0];
        assert!((got - 5.0).abs() < 1e-6, "{}: {got}", backend.name());
    }
}

#[test]
fn transposed_forward_bias_matches_cpu() {
    let g = ConvGeom::transposed(3, 5, 4, 6, 3, [3, 3], 2, [1, 1], [1, 0]).unwrap();
    let r = Init::Random(-1.0, 1.0);
    let p = Pair::new(
        seed(500),
        &[("dy", g.y_len(), r), ("weight", g.weight_len(), r), ("bias", g.ci, r), ("dx", g.x_len(), Init::Output)],
    );
    p.run(&[ConvOp::op(
        g,
        Pass::BackwardInput {
            dy: p.view("dy"),
            weight: p.view("weight"),
            bias: Some(p.view("bias")),
            dx: p.view("dx"),
        },
        false,
    )]);
    p.assert_close("dx", 0..g.x_len(), TOL, "transposed conv forward with bias");
}

/// The CPU backward passes against central differences of L = sum(conv(x, w) + b) * g).
#[test]
fn backward_matches_finite_differences() {
    for g in [
        ConvGeom::conv(2, 2, 5, 6, 3, [3, 2], 2, [1, 0, 0, 1]).unwrap(),
        ConvGeom::transposed(1, 2, 3, 4, 2, [3, 3], 2, [1, 0], [1, 0]).unwrap(),
    ] {
        let mut b = Backend::cpu();
        let lens = [g.x_len(), g.weight_len(), g.co, g.y_len(), g.y_len(), g.x_len(), g.weight_len(), g.co];
        let ids: Vec<_> = lens.iter().map(|&n| b.alloc(n, DType::F32, "fd").unwrap()).collect();
        let v = |i: usize| View::whole(ids[i]);
        let wave = |n: usize, s: f32| (0..n).map(|i| ((i as f32 + 1.0) * s).sin()).collect::<Vec<f32>>();
        for (i, s) in [(0, 0.7), (1, 1.3), (2, 0.4), (4, 2.1)] {
            b.write_f32(ids[i], 0, &wave(lens[i], s)).unwrap();
        }
        let g4 = b.read_f32(ids[4]).unwrap();
        b.execute(&[
            ConvOp::op(g, Pass::BackwardInput { dy: v(4), weight: v(1), bias: None, dx: v(5) }, false),
            ConvOp::op(g, Pass::BackwardWeight { x: v(0), dy: v(4), dweight: v(6) }, false),
            Op::SumAxis(SumAxis {
                x: v(4),
                out: v(7),
                outer: g.n,
                mid: g.co,
                inner: g.oh * g.ow,
                scale: 1.0,
                accumulate: false,
                derivative: None,
            }),
        ])
        .unwrap();
        let loss = |b: &Backend| -> f64 {
            b.execute(&[ConvOp::op(g, Pass::Forward { x: v(0), weight: v(1), bias: Some(v(2)), y: v(3) }, false)])
                .unwrap();
            b.read_f32(ids[3]).unwrap().iter().zip(&g4).map(|(&y, &g)| (y * g) as f64).sum()
        };
        for (buf, grad) in [(0, 5), (1, 6), (2, 7)] {
            let analytic = b.read_f32(ids[grad]).unwrap();
            let numeric = numeric_gradient(&mut b, ids[buf], 1e-2, &loss).unwrap();
            for (i, (a, n)) in analytic.iter().zip(numeric).enumerate() {
                assert!((n - *a as f64).abs() < 2e-3, "{g:?} buffer {buf}[{i}]: analytic {a} numeric {n}");
            }
        }
    }
}

/// Conv forward against cases worked by hand, on both backends (small integers: exact).
/// x is the 3x3 image 1..9, the 2x2 kernel is [[1, 2], [3, 4]], bias 0.5.
#[test]
fn conv_forward_matches_hand_computed_cases() {
    // Stride 1, no padding: y00 = 1*1 + 2*2 + 3*4 + 4*5 = 37, y01 = 2 + 6 + 15 + 24 = 47,
    // y10 = 4 + 10 + 21 + 32 = 67, y11 = 5 + 12 + 24 + 36 = 77.
    let plain = ConvGeom::conv(1, 1, 3, 3, 1, [2, 2], 1, [0; 4]).unwrap();
    // Stride 2, one row of padding on top and one column on the left: y00 sees only x00 under
    // tap (1, 1): 4; y01 sees x01, x02 under taps (1, 0), (1, 1): 3*2 + 4*3 = 18; y10 sees x10,
    // x20 under taps (0, 1), (1, 1): 2*4 + 4*7 = 36; y11 = 1*5 + 2*6 + 3*8 + 4*9 = 77.
    let padded = ConvGeom::conv(1, 1, 3, 3, 1, [2, 2], 2, [1, 0, 1, 0]).unwrap();
    for (g, expected) in [(plain, [37.0, 47.0, 67.0, 77.0]), (padded, [4.0, 18.0, 36.0, 77.0])] {
        assert_eq!((g.oh, g.ow), (2, 2));
        for mut b in [Backend::cpu(), Backend::gpu(crate::harness::gpu()).unwrap()] {
            let ids: Vec<_> = [9, 4, 1, 4].iter().map(|&n| b.alloc(n, DType::F32, "hand conv").unwrap()).collect();
            b.write_f32(ids[0], 0, &(1..=9).map(|v| v as f32).collect::<Vec<_>>()).unwrap();
            b.write_f32(ids[1], 0, &[1.0, 2.0, 3.0, 4.0]).unwrap();
            b.write_f32(ids[2], 0, &[0.5]).unwrap();
            b.write_f32(ids[3], 0, &[f32::NAN; 4]).unwrap();
            let v = |i: usize| View::whole(ids[i]);
            let pass = Pass::Forward { x: v(0), weight: v(1), bias: Some(v(2)), y: v(3) };
            b.execute(&[ConvOp::op(g, pass, false)]).unwrap();
            let want: Vec<f32> = expected.iter().map(|e| e + 0.5).collect();
            assert_eq!(b.read_f32(ids[3]).unwrap(), want, "stride {} on {}", g.stride, b.name());
        }
    }
}

/// The three convolution passes as a training step mixes them: x and y halves, dy, dx and
/// dweight f32. y: see [`assert_same_halves`]; the f32 gradients (from the same halves on both
/// backends) within 1e-4, as at f32; outputs start NaN on the GPU.
#[test]
fn half_convolutions_match_the_half_reference() {
    if !halves_here("half_convolutions_match_the_half_reference") {
        return;
    }
    let geometries = [
        ConvGeom::conv(3, 4, 15, 20, 7, [5, 5], 2, [0; 4]).unwrap(),
        ConvGeom::conv(2, 3, 11, 13, 5, [3, 3], 1, [1, 1, 1, 1]).unwrap(),
        ConvGeom::transposed(2, 8, 9, 13, 3, [3, 3], 2, [1, 0], [1, 1]).unwrap(),
    ];
    for (t, g) in geometries.into_iter().enumerate() {
        let r = Init::Random(-1.0, 1.0);
        let p = Pair::typed(
            seed(950 + t as u64),
            &[
                ("x", g.x_len(), r, DType::F16),
                ("weight", g.weight_len(), r, DType::F32),
                ("bias", g.co.max(g.ci), r, DType::F32),
                ("y", g.y_len(), Init::Output, DType::F16),
                ("dy", g.y_len(), r, DType::F32),
                ("dx", g.x_len(), Init::Output, DType::F32),
                ("dweight", g.weight_len(), Init::Output, DType::F32),
            ],
        );
        let (x, w) = (p.view("x"), p.view("weight"));
        let pass = |pass| ConvOp::op(g, pass, false);
        let ops: Vec<Op> = vec![
            ConvOp::activated(
                g,
                Pass::Forward { x, weight: w, bias: Some(p.view("bias")), y: p.view("y") },
                Some(Kind::Relu),
            ),
            pass(Pass::BackwardInput { dy: p.view("dy"), weight: w, bias: None, dx: p.view("dx") }),
            pass(Pass::BackwardWeight { x, dy: p.view("dy"), dweight: p.view("dweight") }),
        ];
        p.run(&ops);
        assert_same_halves(&p, "y", g.y_len(), &format!("half conv {t} forward"));
        p.assert_close("dx", 0..g.x_len(), REDUCTION_TOLERANCE, &format!("half conv {t} input gradient"));
        p.assert_close("dweight", 0..g.weight_len(), REDUCTION_TOLERANCE, &format!("half conv {t} weight gradient"));
    }
}
