//! Half-precision storage (`--precision f16`): kernels bound to buffers of halves compute in
//! f32 and round once where they store, which the CPU reference does after each op.

use autojoin::data::synthetic;
use autojoin::frame;
use autojoin::graph::Precision;
use autojoin::nn::{Backbone, Objective, Session};
use autojoin::ops::activation::Kind;
use autojoin::ops::adam::AdamConfig;
use autojoin::ops::conv::{ConvGeom, ConvOp, Pass};
use autojoin::ops::loss::LossKind;
use autojoin::ops::matmul::{Matmul, Tiling};
use autojoin::ops::{Backend, DType, Op, View};

use crate::harness::{Init, Pair, REDUCTION_TOLERANCE, describe_seed, gpu, seed};

/// A half holds 11 significant bits: where the backends' f32 results differ in their last bits
/// (another summation order), a store may round the other way, moving that element by up to
/// 2^-11 of itself; ‖gpu−cpu‖/‖cpu‖ ≤ 1e-3 allows that for every element.
const HALF_TOLERANCE: f64 = 1e-3;

/// A buffer of halves written from the same inputs on both backends: within
/// [`HALF_TOLERANCE`], and the same halves in at least 99% of elements (rounding flips are
/// rare; a reference that did not round would match almost nowhere).
fn assert_same_halves(p: &Pair, name: &str, len: usize, what: &str) {
    p.assert_close(name, 0..len, HALF_TOLERANCE, what);
    let (c, g) = (p.cpu.read_f32(p.buf(name)).unwrap(), p.gpu.read_f32(p.buf(name)).unwrap());
    let same = c[..len].iter().zip(&g[..len]).filter(|(a, b)| a.to_bits() == b.to_bits()).count();
    assert!(same * 100 >= len * 99, "{what}: only {same} of {len} halves equal ({})", describe_seed(p.seed));
}

#[test]
fn host_writes_round_to_the_nearest_half_on_both_backends() {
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

/// A product of halves accumulates in f32 and rounds once: [2048, 1, 1] · [1, 1, 1] is 2050
/// (a half; summed in halves it would be 2048, since 2049 rounds to even), and
/// 1.25 × 1.0029296875 = 1.253662109375 rounds to 1.25390625 (spacing 2^-10 there).
#[test]
fn a_half_matmul_accumulates_in_f32_and_rounds_once_worked_by_hand() {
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

/// The three convolution passes as a training step mixes them: x and y halves, dy, dx and
/// dweight f32. y: see [`assert_same_halves`]; the f32 gradients (from the same halves on both
/// backends) within 1e-4, as at f32; outputs start NaN on the GPU.
#[test]
fn half_convolutions_match_the_half_reference() {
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

/// Twenty AutoJoin steps on synthetic frames (batch 8, the same seed and batches) at f16 and at
/// f32 on the GPU: both lower their losses, and f16's loss at every step stays within 0.5% of
/// f32's (measured on lavapipe: 0.022% at worst, with the gradients halves and loss-scaled).
#[test]
fn twenty_half_precision_steps_follow_the_f32_loss_curve() {
    const BATCH: usize = 8;
    const STEPS: usize = 20;
    let (frames, labels) = synthetic::render_many(7, BATCH * 4, frame::WIDTH, frame::HEIGHT);
    let images: Vec<f32> = frame::to_network(&frames);
    let joint = Objective::Joint { lambda1: 1.0, lambda2: 10.0, lambda3: 0.0 };
    let curve = |precision: Precision| -> Vec<f32> {
        let mut net = Backbone::PilotNet.net(BATCH, joint, LossKind::L1, false).unwrap();
        net.graph = net.graph.with_precision(precision);
        let adam = AdamConfig { lr: 1e-3, ..AdamConfig::default() };
        let mut session = Session::new(Backend::gpu(gpu()).unwrap(), net, 3, adam).unwrap();
        (0..STEPS)
            .map(|step| {
                let at = (step % 4) * BATCH;
                let batch = &images[at * frame::LEN..(at + BATCH) * frame::LEN];
                session.reset_losses().unwrap();
                session.set_images(batch, Some(batch)).unwrap();
                session.set_labels(&labels[at..at + BATCH]).unwrap();
                session.train_step().unwrap();
                session.losses().unwrap().iter().map(|(_, v)| v).sum()
            })
            .collect()
    };
    let (full, half) = (curve(Precision::F32), curve(Precision::F16));
    // The four batches' losses repeat each cycle; both runs lower them.
    let cycle = |curve: &[f32], c: usize| curve[4 * c..4 * c + 4].iter().sum::<f32>();
    for (name, curve) in [("f32", &full), ("f16", &half)] {
        assert!(cycle(curve, STEPS / 4 - 1) < cycle(curve, 0), "{name} must learn: {curve:?}");
    }
    let worst = full.iter().zip(&half).map(|(f, h)| ((f - h) / f).abs()).fold(0.0, f32::max);
    eprintln!("f16 loss curve: at worst {:.3}% from f32's", worst * 100.0);
    assert!(worst <= 0.005, "f16 strays {:.2}% from f32 at worst\nf32 {full:?}\nf16 {half:?}", worst * 100.0);
}

/// Adam on gradients of a loss scaled by 1024 (a power of two: dividing it out is exact) moves
/// the parameters exactly as on the unscaled gradients; with one gradient not finite the
/// overflow check flags the step, Adam leaves parameters and moments as they were, and the
/// scale's update halves the scale, counts the skip and clears the flag. Both backends.
#[test]
fn a_scaled_adam_step_is_the_unscaled_one_and_an_overflowed_one_is_skipped() {
    use autojoin::ops::adam::{Adam, AdamConfig};
    use autojoin::ops::loss_scale::{LossScale, State};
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
    use autojoin::ops::adam::{Adam, AdamConfig};
    use autojoin::ops::loss_scale::{LossScale, State};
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

/// A half-precision session whose loss scale starts at 2^24: the steering gradient (10/8 per
/// image, times 2^24) overflows the head's half gradients, so the first steps are skipped
/// (parameters unchanged) and the scale halves each time until a step goes through; the CPU
/// reference skips the same steps.
#[test]
fn half_precision_training_backs_off_an_overflowing_scale() {
    use autojoin::ops::loss_scale::State;
    let (frames, labels) = synthetic::render_many(9, 8, frame::WIDTH, frame::HEIGHT);
    let images = frame::to_network(&frames);
    let joint = Objective::Joint { lambda1: 1.0, lambda2: 10.0, lambda3: 0.0 };
    let mut histories = Vec::new();
    for backend in [Backend::cpu(), Backend::gpu(gpu()).unwrap()] {
        let mut net = Backbone::PilotNet.net(8, joint, LossKind::L1, false).unwrap();
        net.graph = net.graph.with_precision(Precision::F16);
        let mut s = Session::new(backend, net, 3, AdamConfig::default()).unwrap();
        let state = s.built.buffers.loss_scale.expect("f16 sessions scale their loss");
        let top = State { scale: 16_777_216.0, ..State::initial() };
        s.backend.write_u32(state, 0, &top.words()).unwrap();
        s.set_images(&images, Some(&images)).unwrap();
        s.set_labels(&labels).unwrap();
        let mut history = Vec::new();
        for _ in 0..12 {
            let before = s.parameters().unwrap();
            s.train_step().unwrap();
            let after = s.parameters().unwrap();
            history.push((State::from_words(&s.backend.read_u32(state).unwrap()), before == after));
        }
        let name = s.backend.name();
        let skips = history.iter().take_while(|(_, unchanged)| *unchanged).count();
        eprintln!("{name}: {skips} steps skipped before the scale fit");
        assert!(skips >= 1, "{name}: the first step must overflow at 2^24: {history:?}");
        assert!(skips < 12, "{name}: some step must go through: {history:?}");
        let (state, _) = history[skips];
        assert_eq!(state.skipped as usize, skips, "{name}");
        assert_eq!(state.scale, 16_777_216.0 / (1u32 << skips) as f32, "{name}: halved once per skip");
        assert!(history[skips..].iter().all(|(s, unchanged)| !unchanged || s.skipped as usize > skips), "{name}");
        histories.push(history.iter().map(|(s, unchanged)| (s.scale, *unchanged)).collect::<Vec<_>>());
    }
    assert_eq!(histories[0][..4], histories[1][..4], "the CPU reference skips the steps the GPU does");
}

/// Dropping a backend forgets its buffers of halves, so that their memory goes with them.
#[test]
fn a_dropped_backend_forgets_its_halves() {
    let device = gpu();
    let mut backend = Backend::gpu(device.clone()).unwrap();
    let id = backend.alloc(7, DType::F16, "halves").unwrap();
    let Backend::Gpu(memory) = &backend else { unreachable!("a GPU backend") };
    let handle = memory.buffer(id).clone();
    assert!(device.holds_halves(&handle));
    drop(backend);
    assert!(!device.holds_halves(&handle), "the dropped backend's halves are still held");
}
