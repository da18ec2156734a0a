//! Whole networks: training steps on the GPU and on the native CPU backend agree with the
//! reference's; checkpoints round-trip.

use std::sync::Arc;

use autojoin::frame::LEN as IMAGE_LEN;
use autojoin::gpu::{Gpu, TilingMode};
use autojoin::graph::Precision;
use autojoin::models::resnet::{ResNetNorm, ResNetShape};
use autojoin::models::{self, Backbone, Objective, Session};
use autojoin::ops::nn::adam::AdamConfig;
use autojoin::ops::nn::loss::LossKind;
use autojoin::ops::{Backend, DType};
use rand::{Rng, SeedableRng};

use crate::harness::{assert_close, describe_seed, gpu, halves_here, native, seed};
use autojoin::data::synthetic;
use autojoin::frame;

fn batch(seed: u64, n: usize) -> (Vec<f32>, Vec<f32>) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let images = (0..n * IMAGE_LEN).map(|_| rng.random_range(0.0..1.0)).collect();
    let labels = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    (images, labels)
}

const JOINT: Objective = Objective::Joint { lambda1: 1.0, lambda2: 10.0, lambda3: 0.0 };

/// Three Adam steps from the same parameters and batches on both backends; the loss names the
/// objective reports. Tolerances (‖gpu−cpu‖/‖cpu‖): parameters ≤ `tolerances.0`; the updates
/// themselves (parameters minus their initial values, about lr per step under Adam) ≤
/// `tolerances.1`,
/// since Adam divides each gradient by its own magnitude and so amplifies rounding in the few
/// near-zero gradients.
fn three_steps_agree(backbone: Backbone, objective: Objective, losses: &[&str], tolerances: (f64, f64), test: u64) {
    three_steps_agree_at(gpu(), Precision::F32, backbone, objective, losses, (1e-4, tolerances.0, tolerances.1), test);
}

/// As [`three_steps_agree`] on `device` with activations stored at `precision`; `tolerances`
/// are those of the losses, the parameters and the updates.
fn three_steps_agree_at(
    device: Arc<Gpu>,
    precision: Precision,
    backbone: Backbone,
    objective: Objective,
    losses: &[&str],
    tolerances: (f64, f64, f64),
    test: u64,
) {
    let s = seed(test);
    let adam = AdamConfig { lr: 1e-3, ..AdamConfig::default() };
    let make = |backend| {
        let mut net = backbone.net(2, objective, LossKind::L1, false).unwrap();
        net.graph = net.graph.with_precision(precision);
        Session::new(backend, net, 11, adam).unwrap()
    };
    let mut cpu = make(Backend::cpu());
    let mut under_test = [make(Backend::gpu(device).unwrap()), make(native())];
    let initial = cpu.parameters().unwrap();
    for sess in &under_test {
        assert_eq!(
            initial,
            sess.parameters().unwrap(),
            "same seed, same initial parameters on {}",
            sess.backend.name()
        );
    }
    for step in 0..3 {
        let (images, labels) = batch(s + step, 2);
        for sess in std::iter::once(&mut cpu).chain(&mut under_test) {
            sess.reset_losses().unwrap();
            sess.set_images(&images, None).unwrap();
            sess.set_labels(&labels).unwrap();
            sess.train_step().unwrap();
        }
        let c = cpu.losses().unwrap();
        let values = |l: &[(String, f32)]| l.iter().map(|(_, v)| *v).collect::<Vec<f32>>();
        assert_eq!(c.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(), losses);
        for sess in &under_test {
            let what = format!(
                "{backbone:?} {precision:?} step {step} losses on {} ({})",
                sess.backend.name(),
                describe_seed(s)
            );
            assert_close(&values(&c), &values(&sess.losses().unwrap()), tolerances.0, &what);
        }
    }
    let c = cpu.parameters().unwrap();
    let dc: Vec<f32> = c.iter().zip(&initial).map(|(a, b)| a - b).collect();
    assert!(dc.iter().any(|&d| d != 0.0), "training must move the parameters");
    for sess in &under_test {
        let (g, name) = (sess.parameters().unwrap(), sess.backend.name());
        assert_close(&c, &g, tolerances.1, &format!("{backbone:?} {precision:?} parameters after 3 steps on {name}"));
        let dg: Vec<f32> = g.iter().zip(&initial).map(|(a, b)| a - b).collect();
        assert_close(
            &dc,
            &dg,
            tolerances.2,
            &format!("{backbone:?} {precision:?} parameter updates after 3 steps on {name}"),
        );
    }
}

#[test]
fn three_training_steps_agree_on_cpu_and_gpu() {
    three_steps_agree(Backbone::PilotNet, JOINT, &["reconstruction", "regression"], (1e-5, 1e-2), 1234);
}

/// A narrow ResNet on ResNet-50's code path (base width 4, one bottleneck per stage: stem,
/// max-pool, every BatchNorm in training mode, downsamples, global pooling), Standard's and
/// AutoJoin's objectives. The running statistics are part of the parameters compared; batch
/// statistics summed in another order (f64 on the CPU, an f32 tree on the GPU) and then divided
/// by a small standard deviation move them most, hence 1e-4 for the parameters.
#[test]
fn three_resnet_steps_agree_on_cpu_and_gpu() {
    let narrow = Backbone::ResNet(ResNetShape { base: 4, blocks: [1, 1, 1, 1], norm: ResNetNorm::Batch });
    three_steps_agree(narrow, Objective::Regression, &["regression"], (1e-4, 2e-2), 1235);
    three_steps_agree(narrow, JOINT, &["reconstruction", "regression"], (1e-4, 2e-2), 1236);
}

/// The same narrow ResNet with AugMax's DuBIN (instance statistics on half of every stage 1-3
/// block's bn1, every other normalisation a DualBN), one sample of the two through each
/// BatchNorm of every DualBN. Each of those sees one sample, so its statistics divide by the
/// smallest spreads of all: the parameters' tolerance is 2e-4 (measured: 1.3e-4 on the native
/// backend, whose GEMMs block the sums in yet another order).
#[test]
fn three_dubin_resnet_steps_agree_on_cpu_and_gpu() {
    let shape = ResNetShape { base: 4, blocks: [1, 1, 1, 1], norm: ResNetNorm::Batch };
    let dubin = Backbone::ResNet(shape.dubin(autojoin::graph::Route { main: 1, of: 2 }));
    three_steps_agree(dubin, Objective::Regression, &["regression"], (2e-4, 2e-2), 1237);
}

/// The gradient with respect to the input image (for FGSM/PGD), from a program that computes
/// gradients without updating, agrees on both backends.
#[test]
fn input_gradient_agrees_on_cpu_and_gpu() {
    let (images, labels) = batch(seed(77), 3);
    let mut grads = Vec::new();
    for backend in [Backend::cpu(), Backend::gpu(gpu()).unwrap(), native()] {
        let mut net = models::pilotnet(3, Objective::Regression).unwrap();
        net.graph.want_grad(net.tensors.image);
        let image = net.tensors.image;
        let mut sess = Session::new(backend, net, 5, AdamConfig::default()).unwrap();
        sess.set_images(&images, None).unwrap();
        sess.set_labels(&labels).unwrap();
        // A program with gradients and no update, as an attack step needs.
        let before = sess.parameters().unwrap();
        sess.compile("attack", &sess.gradient_ops(autojoin::graph::Mode::Eval)).unwrap();
        sess.run("attack").unwrap();
        let g = sess.built.grad(image).expect("input gradient requested");
        grads.push(sess.backend.read_f32(g.buf).unwrap());
        // Without the parameter gradients the input's is the same.
        sess.compile("input only", &sess.input_gradient_ops(autojoin::graph::Mode::Eval)).unwrap();
        sess.run("input only").unwrap();
        assert_eq!(&sess.backend.read_f32(g.buf).unwrap(), grads.last().unwrap(), "input gradient alone");
        assert_eq!(sess.parameters().unwrap(), before, "a gradient program leaves the parameters alone");
        assert!(sess.run("nope").is_err(), "an unknown program is an error");
    }
    assert!(grads[0].iter().any(|&v| v != 0.0));
    assert_close(&grads[0], &grads[1], 1e-4, "d loss / d image on the GPU");
    assert_close(&grads[0], &grads[2], 1e-4, "d loss / d image on the native backend");
}

#[test]
fn checkpoints_round_trip_and_name_bad_tensors() {
    let dir = std::env::temp_dir().join(format!("autojoin-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    let net = models::pilotnet(1, Objective::Joint { lambda1: 1.0, lambda2: 10.0, lambda3: 0.0 }).unwrap();
    let params = net.graph.params.clone();
    let values = params.initial_values(9);
    models::save_safetensors(&path, &params, &values, None).unwrap();
    assert_eq!(models::load_safetensors(&path, &params).unwrap(), values);

    // A network without the decoder misses tensors the file has: refused, naming one.
    let small = models::pilotnet(1, Objective::Regression).unwrap().graph.params;
    let err = models::load_safetensors(&path, &small).unwrap_err().to_string();
    assert!(err.contains("unexpected tensor(s): decoder.deconv1.bias, decoder.deconv1.weight,"), "{err}");
    // And the other way round: a file without the decoder lacks tensors the network needs.
    let small_path = dir.join("small.safetensors");
    models::save_safetensors(&small_path, &small, &small.initial_values(1), None).unwrap();
    let err = models::load_safetensors(&small_path, &params).unwrap_err().to_string();
    assert!(err.contains("10 missing tensor(s): decoder.fc.weight, decoder.fc.bias,"), "{err}");
    // Garbage is an error, not a panic.
    std::fs::write(&path, b"not a checkpoint").unwrap();
    assert!(models::load_safetensors(&path, &params).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Activations stored as halves on both backends (the CPU rounds where the GPU stores), on
/// PilotNet's AutoJoin step. A store that rounds the other way on one backend (their f32
/// results differ in the last bits) moves a value by 2^-11 of itself, and Adam's normalised
/// step passes that on to the updates, hence looser bounds than at f32: losses ≤ 1e-4,
/// parameters ≤ 5e-4, updates ≤ 5e-2.
#[test]
fn three_half_precision_steps_agree_on_cpu_and_gpu() {
    if !halves_here("three_half_precision_steps_agree_on_cpu_and_gpu") {
        return;
    }
    let joint = ["reconstruction", "regression"];
    three_steps_agree_at(gpu(), Precision::F16, Backbone::PilotNet, JOINT, &joint, (1e-4, 5e-4, 5e-2), 1240);
}

/// The layout a discrete GPU runs, where `TilingMode::Auto` picks a tiling per shape (lavapipe
/// always takes registers): here every GEMM staged through workgroup memory and every fused
/// activation's derivative read inside the GEMMs' loads, with no derivative passes. PilotNet's AutoJoin step at f32 and f16 and the narrow ResNet's, at the
/// tolerances of the tests above.
#[test]
fn three_steps_agree_in_the_discrete_gpu_layout() {
    let staged = Arc::new(Gpu::new(autojoin::ops::needs::request).unwrap());
    staged.set_tiling_mode(TilingMode::Staged);
    assert!(!Backend::gpu(staged.clone()).unwrap().prefers_derivative_passes());
    let joint = ["reconstruction", "regression"];
    let narrow = Backbone::ResNet(ResNetShape { base: 4, blocks: [1, 1, 1, 1], norm: ResNetNorm::Batch });
    for (t, precision, backbone, tolerances) in [
        (1260, Precision::F32, Backbone::PilotNet, (1e-4, 1e-5, 1e-2)),
        (1261, Precision::F16, Backbone::PilotNet, (1e-4, 5e-4, 5e-2)),
        (1262, Precision::F32, narrow, (1e-4, 1e-4, 2e-2)),
    ] {
        if precision == Precision::F16 && !halves_here("three_steps_agree_in_the_discrete_gpu_layout") {
            continue;
        }
        three_steps_agree_at(staged.clone(), precision, backbone, JOINT, &joint, tolerances, t);
    }
}

/// After one step at f16 on both backends, every activation stored as halves holds nearly the
/// same halves: the network input, the clean image and the first layer's output (computed
/// from the same inputs on both) are the same halves in at least 99% of elements (where the
/// reference did not round as the GPU stores, almost none would be), and every later one is
/// within 5e-3 of the reference overall, as single rounding flips compound layer by layer
/// (measured: PilotNet's fc1 holds 57% equal halves, the narrow ResNet's last block 28%).
#[test]
fn half_precision_activations_hold_the_reference_halves() {
    if !halves_here("half_precision_activations_hold_the_reference_halves") {
        return;
    }
    let narrow = Backbone::ResNet(ResNetShape { base: 4, blocks: [1, 1, 1, 1], norm: ResNetNorm::Batch });
    for (t, backbone) in [Backbone::PilotNet, narrow].into_iter().enumerate() {
        let s = seed(1250 + t as u64);
        let (images, labels) = batch(s, 2);
        let stepped = |backend| {
            let mut net = backbone.net(2, JOINT, LossKind::L1, false).unwrap();
            net.graph = net.graph.with_precision(Precision::F16);
            let mut session = Session::new(backend, net, 11, AdamConfig::default()).unwrap();
            session.set_images(&images, Some(&images)).unwrap();
            session.set_labels(&labels).unwrap();
            session.train_step().unwrap();
            session
        };
        let (cpu, gpu_session) = (stepped(Backend::cpu()), stepped(Backend::gpu(gpu()).unwrap()));
        let mut checked = 0;
        let nodes = &cpu.built.graph.nodes;
        let inputs: Vec<_> = nodes.iter().filter(|n| n.inputs.is_empty()).map(|n| n.output).collect();
        for node in nodes {
            let buf = cpu.built.value(node.output).buf;
            if cpu.backend.dtype(buf) != DType::F16 {
                continue;
            }
            let (c, g) = (cpu.backend.read_f32(buf).unwrap(), gpu_session.backend.read_f32(buf).unwrap());
            let same = c.iter().zip(&g).filter(|(a, b)| a.to_bits() == b.to_bits()).count();
            let what = format!("{backbone:?} {} ({})", node.name, describe_seed(s));
            if node.inputs.iter().all(|t| inputs.contains(t)) {
                assert!(same * 100 >= c.len() * 99, "{what}: only {same} of {} halves equal", c.len());
            }
            assert_close(&c, &g, 5e-3, &what);
            checked += 1;
        }
        assert!(checked >= 10, "{backbone:?}: only {checked} tensors hold halves");
    }
}

/// Twenty AutoJoin steps on synthetic frames (batch 8, the same seed and batches) at f16 and at
/// f32 on the GPU: both lower their losses, and f16's loss at every step stays within 0.5% of
/// f32's (measured on lavapipe: 0.022% at worst, with the gradients halves and loss-scaled).
#[test]
fn twenty_half_precision_steps_follow_the_f32_loss_curve() {
    if !halves_here("twenty_half_precision_steps_follow_the_f32_loss_curve") {
        return;
    }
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
