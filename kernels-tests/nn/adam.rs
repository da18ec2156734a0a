//! Adam against the CPU reference, by hand, on loss-scaled gradients and across skipped steps.

use crate::harness::{ELEMENTWISE_TOLERANCE, Init, Pair, gpu, seed};
use autojoin::ops::nn::adam::{Adam, AdamConfig};
use autojoin::ops::{Backend, DType, View};

#[test]
fn adam_matches_cpu_over_several_steps() {
    let n = 10_007;
    let r = Init::Random(-1.0, 1.0);
    let mut p = Pair::new(
        seed(900),
        &[
            ("params", n, r),
            ("grads", n, r),
            ("m", n + 5, Init::Output),
            ("v", n + 5, Init::Output),
            ("scalars", 3, Init::Output),
        ],
    );
    // Moments start at zero on both backends, as a fresh optimiser's.
    let (m, v, scalars) = (p.buf("m"), p.buf("v"), p.buf("scalars"));
    for b in p.all_mut() {
        for id in [m, v] {
            b.write_f32(id, 0, &vec![0.0; n + 5]).unwrap();
        }
    }
    let config = AdamConfig { lr: 1e-2, ..AdamConfig::default() };
    let adam = Adam {
        config,
        params: p.view("params"),
        grads: p.view("grads"),
        m: p.at("m", 5),
        v: p.at("v", 5),
        n,
        scalars: p.view("scalars"),
        loss_scale: None,
    };
    for t in 1..=3 {
        for b in p.all_mut() {
            b.write_f32(scalars, 0, &config.step_scalars(t)).unwrap();
        }
        p.run(&[adam.clone().op()]);
    }
    p.assert_close("params", 0..n, ELEMENTWISE_TOLERANCE, "parameters after 3 Adam steps");
    p.assert_close("m", 5..n + 5, ELEMENTWISE_TOLERANCE, "first moment");
    p.assert_close("v", 5..n + 5, ELEMENTWISE_TOLERANCE, "second moment");
}

#[test]
fn adam_first_step_moves_each_parameter_by_lr() {
    // With m = v = 0, step 1 gives m/bc1 = g and sqrt(v/bc2) = |g|: every parameter moves by
    // lr * sign(g) (up to eps), whatever the gradient's size. PyTorch behaves the same.
    let mut b = Backend::gpu(crate::harness::gpu()).unwrap();
    let ids: Vec<_> = [3, 3, 3, 3, 3].iter().map(|&n| b.alloc(n, DType::F32, "adam").unwrap()).collect();
    b.write_f32(ids[0], 0, &[1.0, 1.0, 1.0]).unwrap();
    b.write_f32(ids[1], 0, &[0.5, -1e-3, 40.0]).unwrap();
    let config = AdamConfig { lr: 0.1, ..AdamConfig::default() };
    b.write_f32(ids[4], 0, &config.step_scalars(1)).unwrap();
    let v = |i: usize| View::whole(ids[i]);
    b.execute(&[
        Adam { config, params: v(0), grads: v(1), m: v(2), v: v(3), n: 3, scalars: v(4), loss_scale: None }.op()
    ])
    .unwrap();
    let p = b.read_f32(ids[0]).unwrap();
    for (got, want) in p.iter().zip([0.9, 1.1, 0.9]) {
        assert!((got - want).abs() < 1e-5, "{p:?}");
    }
}

/// Adam on gradients of a loss scaled by 1024 (a power of two: dividing it out is exact) moves
/// the parameters exactly as on the unscaled gradients; with one gradient not finite the
/// overflow check flags the step, Adam leaves parameters and moments as they were, and the
/// scale's update halves the scale, counts the skip and clears the flag. Both backends.
#[test]
fn a_scaled_adam_step_is_the_unscaled_one_and_an_overflowed_one_is_skipped() {
    use autojoin::ops::nn::adam::{Adam, AdamConfig};
    use autojoin::ops::nn::loss_scale::{LossScale, State};
    for mut b in [Backend::cpu(), Backend::gpu(gpu()).unwrap()] {
        let n = 5;
        let alloc = |b: &mut Backend, what| b.alloc(n, DType::F32, what).unwrap();
        let (params, plain_params) = (alloc(&mut b, "params"), alloc(&mut b, "plain params"));
        let (grads, plain_grads) = (alloc(&mut b, "grads"), alloc(&mut b, "plain grads"));
        let moments: Vec<_> = (0..4).map(|_| alloc(&mut b, "moment")).collect();
        let scalars = b.alloc(3, DType::F32, "scalars").unwrap();
        let state = b.alloc(State::WORDS, DType::U32, "loss scale").unwrap();
        let g = [0.5f32, -2.0, 1e-3, 0.0, 7.0];
        let config = AdamConfig { lr: 1e-2, ..AdamConfig::default() };
        for (id, values) in [(params, [1.0, -1.0, 0.5, 2.0, 0.0]), (plain_params, [1.0, -1.0, 0.5, 2.0, 0.0])] {
            b.write_f32(id, 0, &values).unwrap();
        }
        b.write_f32(plain_grads, 0, &g).unwrap();
        b.write_f32(grads, 0, &g.map(|x| x * 1024.0)).unwrap();
        b.write_f32(scalars, 0, &config.step_scalars(1)).unwrap();
        b.write_u32(state, 0, &State { scale: 1024.0, clean_steps: 0, overflowed: false, skipped: 0 }.words()).unwrap();
        let v = View::whole;
        let adam = |p, g, m, mv, scale| {
            Adam { config, params: v(p), grads: v(g), m: v(m), v: v(mv), n, scalars: v(scalars), loss_scale: scale }
                .op()
        };
        let scaled_step = [
            LossScale::FindOverflow { grads: v(grads), n, state: v(state) }.op(),
            adam(params, grads, moments[0], moments[1], Some(v(state))),
            LossScale::Update { state: v(state), interval: 2000 }.op(),
        ];
        b.execute(&scaled_step).unwrap();
        b.execute(&[adam(plain_params, plain_grads, moments[2], moments[3], None)]).unwrap();
        let name = b.name();
        assert_eq!(b.read_f32(params).unwrap(), b.read_f32(plain_params).unwrap(), "{name}: scaled = unscaled");
        let after_one = State::from_words(&b.read_u32(state).unwrap());
        assert_eq!(after_one, State { scale: 1024.0, clean_steps: 1, overflowed: false, skipped: 0 }, "{name}");
        // An overflowed step: nothing moves, the scale halves.
        let before = (b.read_f32(params).unwrap(), b.read_f32(moments[0]).unwrap(), b.read_f32(moments[1]).unwrap());
        b.write_f32(grads, 0, &[1.0, f32::INFINITY, 1.0, 1.0, 1.0]).unwrap();
        b.write_f32(scalars, 0, &config.step_scalars(2)).unwrap();
        b.execute(&scaled_step).unwrap();
        let after = (b.read_f32(params).unwrap(), b.read_f32(moments[0]).unwrap(), b.read_f32(moments[1]).unwrap());
        assert_eq!(before, after, "{name}: an overflowed step changes nothing");
        let skipped = State::from_words(&b.read_u32(state).unwrap());
        assert_eq!(skipped, State { scale: 512.0, clean_steps: 0, overflowed: false, skipped: 1 }, "{name}");
    }
}

/// A skipped step does not count, as with PyTorch's GradScaler (which then does not call the
/// optimizer): g1, an overflowed step, g2 at host steps 1, 2, 3 leave the parameters where g1, g2
/// at steps 1, 2 do. Counting the skip would use step 3's bias corrections for g2 (bc1 0.271 for
/// 0.19, bc2 0.003 for 0.002), moving these parameters up to 4e-4 away; the bias corrections
/// computed back in f32 cost about 1e-4 of a step (lr 1e-2) at worst.
#[test]
fn a_skipped_step_does_not_count_for_the_bias_corrections() {
    use autojoin::ops::nn::adam::{Adam, AdamConfig};
    use autojoin::ops::nn::loss_scale::{LossScale, State};
    let (g1, g2) = ([0.5f32, -2.0, 1e-3, 0.0, 7.0], [-0.25f32, 3.0, 1e-3, 1.0, 6.0]);
    let overflowed = [1.0, f32::INFINITY, 1.0, 1.0, 1.0];
    let config = AdamConfig { lr: 1e-2, ..AdamConfig::default() };
    for mut b in [Backend::cpu(), Backend::gpu(gpu()).unwrap()] {
        let name = b.name();
        let mut run = |steps: &[[f32; 5]]| {
            let n = 5;
            let alloc = |b: &mut Backend, len, dtype, what| b.alloc(len, dtype, what).unwrap();
            let [params, grads, m, v] = ["params", "grads", "m", "v"].map(|w| alloc(&mut b, n, DType::F32, w));
            let scalars = alloc(&mut b, 3, DType::F32, "scalars");
            let state = alloc(&mut b, State::WORDS, DType::U32, "loss scale");
            b.write_f32(params, 0, &[1.0, -1.0, 0.5, 2.0, 0.0]).unwrap();
            b.write_u32(state, 0, &State::initial().words()).unwrap();
            let view = View::whole;
            let step = [
                LossScale::FindOverflow { grads: view(grads), n, state: view(state) }.op(),
                Adam {
                    config,
                    params: view(params),
                    grads: view(grads),
                    m: view(m),
                    v: view(v),
                    n,
                    scalars: view(scalars),
                    loss_scale: Some(view(state)),
                }
                .op(),
                LossScale::Update { state: view(state), interval: 2000 }.op(),
            ];
            for (t, g) in steps.iter().enumerate() {
                let scale = State::from_words(&b.read_u32(state).unwrap()).scale;
                b.write_f32(grads, 0, &g.map(|x| x * scale)).unwrap();
                b.write_f32(scalars, 0, &config.step_scalars(t as u64 + 1)).unwrap();
                b.execute(&step).unwrap();
            }
            (b.read_f32(params).unwrap(), State::from_words(&b.read_u32(state).unwrap()).skipped)
        };
        let (with_skip, skipped) = run(&[g1, overflowed, g2]);
        let (without, _) = run(&[g1, g2]);
        assert_eq!(skipped, 1, "{name}: the middle step overflowed");
        for (i, (a, b)) in with_skip.iter().zip(&without).enumerate() {
            assert!((a - b).abs() <= 1e-6, "{name}: parameter {i}: {a} after a skip, {b} without it");
        }
    }
}
