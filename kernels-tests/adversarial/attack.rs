//! FGSM/PGD kernels against their CPU reference: exact (sign and clamps only), and a case by hand.

use autojoin::ops::adversarial::attack::{Attack, Form};
use autojoin::ops::{Backend, DType, View};

use crate::harness::{Init, Pair, seed};

/// Exact agreement: the kernels only add ±alpha, clamp and draw 24-bit uniforms.
const TOL: f64 = 0.0;

#[test]
fn attack_start_and_step_match_cpu_exactly() {
    for (t, &n) in [1usize, 257, 10_007].iter().enumerate() {
        let mut p = Pair::new(
            seed(700 + t as u64),
            &[("x0", n + 1, Init::Random(0.0, 1.0)), ("grad", n, Init::Random(-1.0, 1.0)), ("x", n + 3, Init::Output)],
        );
        // A third of the gradient exactly zero: sign(0) = 0 leaves those pixels where they are.
        let grad = p.buf("grad");
        let mut g = p.cpu.read_f32(grad).unwrap();
        g.iter_mut().step_by(3).for_each(|v| *v = 0.0);
        for b in p.all_mut() {
            b.write_f32(grad, 0, &g).unwrap();
        }
        let (x, x0) = (p.at("x", 3), p.at("x0", 1));
        let epsilon = 0.05;
        p.run(&[Attack { form: Form::Start { key: 9 }, x, x0, n, epsilon }.op()]);
        p.assert_close("x", 3..n + 3, TOL, &format!("random start n={n}"));
        for _ in 0..3 {
            p.run(&[Attack { form: Form::Step { grad: p.view("grad"), alpha: 0.02 }, x, x0, n, epsilon }.op()]);
        }
        p.assert_close("x", 3..n + 3, TOL, &format!("three steps n={n}"));
        let (xs, clean) = (p.gpu.read_f32(p.buf("x")).unwrap(), p.gpu.read_f32(p.buf("x0")).unwrap());
        for i in 0..n {
            let (v, c) = (xs[i + 3], clean[i + 1]);
            assert!((0.0..=1.0).contains(&v) && (v - c).abs() <= epsilon + 1e-6, "pixel {i}: {v} from {c}");
        }
    }
}

/// x0 = [0.5, 0, 1, 0.3], x = [0.55, 0, 1, 0.3], grad signs [+, -, +, 0], alpha 0.1, eps 0.08:
/// x + alpha sign = [0.65, -0.1, 1.1, 0.3], into the ball [0.58, -0.08, 1.08, 0.3], into [0, 1]
/// [0.58, 0, 1, 0.3].
#[test]
fn an_attack_step_worked_by_hand() {
    for mut b in [Backend::cpu(), Backend::gpu(crate::harness::gpu()).unwrap()] {
        let ids: Vec<_> = (0..3).map(|_| b.alloc(4, DType::F32, "attack").unwrap()).collect();
        b.write_f32(ids[0], 0, &[0.5, 0.0, 1.0, 0.3]).unwrap();
        b.write_f32(ids[1], 0, &[2.0, -0.5, 1e-9, 0.0]).unwrap();
        b.write_f32(ids[2], 0, &[0.55, 0.0, 1.0, 0.3]).unwrap();
        let v = |i: usize| View::whole(ids[i]);
        let step = Attack { form: Form::Step { grad: v(1), alpha: 0.1 }, x: v(2), x0: v(0), n: 4, epsilon: 0.08 };
        b.execute(&[step.op()]).unwrap();
        let got = b.read_f32(ids[2]).unwrap();
        let want = [0.58f32, 0.0, 1.0, 0.3];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-6, "{got:?} on {}", b.name());
        }
    }
}
