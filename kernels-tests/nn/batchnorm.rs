//! ResNet's layer kinds (BatchNorm2d, MaxPool2d, global average pooling, bias-free convolutions,
//! the residual add) and AugMax's DuBIN and DualBN on the GPU against the CPU reference, in both
//! modes, and their gradients against finite differences.

use autojoin::graph::{Bias, Built, Graph, Mode, Route, TensorId};
use autojoin::ops::Backend;
use autojoin::ops::nn::activation::Kind;
use autojoin::ops::nn::loss::LossKind;
use rand::{Rng, SeedableRng};

use crate::harness::{assert_close, describe_seed, gpu, native, seed};

/// A residual block at odd sizes (input [3, 7, 9], 5 channels, batch 3): conv without bias,
/// BatchNorm, ReLU, max-pool, a 1x1 conv, BatchNorm, the residual add, global average pooling.
/// With `dubin`, bn1 is a DuBIN (2 channels of instance statistics; in training 1 sample through
/// the main BatchNorm and 2 through the auxiliary one, in evaluation all 3 through the main one)
/// and bn2 a DualBN routed to the auxiliary BatchNorm in both modes.
fn block(dubin: bool) -> (Graph, TensorId, TensorId, TensorId) {
    let mut g = Graph::new(3);
    let x = g.input("x", &[3, 7, 9]);
    let label = g.input("label", &[1]);
    g.want_grad(x);
    let h = g.conv2d("conv1", x, 5, [3, 3], 1, [1; 4], Bias::No).unwrap();
    let h = if dubin { g.dual_norm2d("bn1", h, true, Route { main: 1, of: 3 }) } else { g.batch_norm2d("bn1", h) };
    let h = g.activation(Kind::Relu, h.unwrap());
    let pooled = g.max_pool2d("maxpool", h, 3, 2, 1).unwrap();
    let h = g.conv2d("conv2", pooled, 5, [1, 1], 1, [0; 4], Bias::No).unwrap();
    let h = if dubin { g.dual_norm2d("bn2", h, false, Route::AUX) } else { g.batch_norm2d("bn2", h) }.unwrap();
    let h = g.add("residual", h, pooled).unwrap();
    let h = g.activation(Kind::Relu, h);
    let z = g.global_avg_pool("avgpool", h).unwrap();
    let angle = g.linear("fc", z, 1, Bias::Yes);
    g.loss("l1", LossKind::L1, 1.0, angle, label).unwrap();
    (g, x, label, angle)
}

/// Training mode then evaluation mode, each forward and backward, on one backend: (prediction,
/// parameter gradients, input gradient) per mode and the parameters after (running statistics
/// updated by the training pass).
fn run(backend: &mut Backend, dubin: bool, images: &[f32], labels: &[f32]) -> Vec<(String, Vec<f32>)> {
    let (g, x, label, angle) = block(dubin);
    let built: Built = g.build(backend, 5).unwrap();
    backend.write_f32(built.value(x).buf, 0, images).unwrap();
    backend.write_f32(built.value(label).buf, 0, labels).unwrap();
    let mut out = Vec::new();
    for mode in [Mode::Train, Mode::Eval] {
        let grads = built.grad(x).unwrap();
        // Poison what the pass writes: every value must come from it.
        let n = backend.read_f32(built.buffers.grads).unwrap().len();
        backend.write_f32(built.buffers.grads, 0, &vec![f32::NAN; n]).unwrap();
        backend.write_f32(grads.buf, 0, &vec![f32::NAN; images.len()]).unwrap();
        let mut ops = built.forward(mode, true, false);
        ops.extend(built.backward(mode, true));
        backend.execute(&ops).unwrap();
        out.push((format!("{mode:?} prediction"), backend.read_f32(built.value(angle).buf).unwrap()));
        out.push((format!("{mode:?} parameter gradients"), backend.read_f32(built.buffers.grads).unwrap()));
        out.push((format!("{mode:?} input gradient"), backend.read_f32(grads.buf).unwrap()));
        out.push((format!("parameters after {mode:?}"), backend.read_f32(built.buffers.params).unwrap()));
    }
    out
}

/// The block's parameter and input gradients on the CPU reference against central finite
/// differences through the batch statistics (training mode); running statistics get none.
#[test]
fn resnet_layers_autograd_matches_finite_differences() {
    for dubin in [false, true] {
        autograd_matches_finite_differences(dubin);
    }
}

fn autograd_matches_finite_differences(dubin: bool) {
    let (g, x, label, _) = block(dubin);
    let mut backend = Backend::cpu();
    let built = g.build(&mut backend, 3).unwrap();
    let values: Vec<f32> = (0..built.len(x)).map(|i| ((i as f32 + 1.0) * 0.713).sin() * 1.3 + 0.1).collect();
    backend.write_f32(built.value(x).buf, 0, &values).unwrap();
    backend.write_f32(built.value(label).buf, 0, &[0.9, -0.4, 0.2]).unwrap();
    let mut ops = built.forward(Mode::Train, true, false);
    ops.extend(built.backward(Mode::Train, true));
    backend.execute(&ops).unwrap();
    let param_grads = backend.read_f32(built.buffers.grads).unwrap();
    let input_grad = backend.read_f32(built.grad(x).unwrap().buf).unwrap();
    for p in built.graph.params.iter().map(|(_, p)| p).filter(|p| !p.trained) {
        assert!(param_grads[p.offset..p.offset + p.len].iter().all(|&v| v == 0.0), "{} got a gradient", p.name);
    }
    let forward = built.forward(Mode::Train, false, false);
    let loss = |b: &Backend| -> f64 {
        b.execute(&forward).unwrap();
        b.read_f32(built.buffers.losses).unwrap().iter().map(|&v| v as f64).sum()
    };
    let mut check = |buf, analytic: &[f32], what: &str| {
        let numeric = autojoin::ops::numeric_gradient(&mut backend, buf, 1e-3, &loss).unwrap();
        for (i, (&a, n)) in analytic.iter().zip(numeric).enumerate() {
            let a = a as f64;
            assert!((n - a).abs() <= 3e-3 + 3e-2 * a.abs(), "{what}[{i}] (DuBIN {dubin}): analytic {a} numeric {n}");
        }
    };
    check(built.buffers.params, &param_grads, "parameter gradient");
    check(built.value(x).buf, &input_grad, "input gradient");
}

/// On the GPU and the native backend: ‖actual − cpu‖ / ‖cpu‖ ≤ 1e-4 (f32 reductions in a
/// different order).
#[test]
fn resnet_layers_agree_on_every_backend_in_both_modes() {
    let s = seed(6000);
    let mut rng = rand::rngs::StdRng::seed_from_u64(s);
    let images: Vec<f32> = (0..3 * 3 * 7 * 9).map(|_| rng.random_range(-1.0..1.0)).collect();
    let labels: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
    for dubin in [false, true] {
        let cpu = run(&mut Backend::cpu(), dubin, &images, &labels);
        for mut backend in [Backend::gpu(gpu()).unwrap(), native()] {
            let name = backend.name();
            let actual = run(&mut backend, dubin, &images, &labels);
            for ((what, c), (_, g)) in cpu.iter().zip(&actual) {
                let what = format!("{what}, DuBIN {dubin} on {name} ({})", describe_seed(s));
                assert!(g.iter().all(|v| v.is_finite()), "{what}: a value was not written");
                assert_close(c, g, 1e-4, &what);
            }
        }
    }
}

/// Instance statistics on a slice of the channels, by hand: x [n 2, 2 channels, hw 2] with
/// channel 0 the slice: sample 0 holds 1, 3 (mean 2, variance 1), sample 1 holds 0, 4 (mean 2,
/// variance 4), so both normalise to -1, 1 (within eps), and gamma 2, beta 0.5 give -1.5, 2.5.
/// Channel 1 is another part's: left as it was (NaN).
#[test]
fn instance_statistics_on_a_channel_slice_worked_by_hand() {
    use autojoin::ops::nn::batchnorm::{BatchNorm, BatchNormOp, BnPass, Statistics};
    use autojoin::ops::{DType, View};
    for mut b in [Backend::cpu(), Backend::gpu(gpu()).unwrap(), native()] {
        let x = b.alloc(8, DType::F32, "x").unwrap();
        b.write_f32(x, 0, &[1.0, 3.0, 7.0, 7.0, 0.0, 4.0, 7.0, 7.0]).unwrap();
        let y = b.alloc(8, DType::F32, "y").unwrap();
        b.write_f32(y, 0, &[f32::NAN; 8]).unwrap();
        let params = b.alloc(2, DType::F32, "params").unwrap();
        b.write_f32(params, 0, &[2.0, 0.5]).unwrap();
        let stats = b.alloc(8, DType::F32, "stats").unwrap();
        let bn = BatchNorm {
            n: 2,
            c: 1,
            hw: 2,
            stride: 2,
            gamma: View::at(params, 0),
            beta: View::at(params, 1),
            statistics: Statistics::Instance,
            stats: View::whole(stats),
        };
        let (x, y) = (View::whole(x), View::whole(y));
        // Asking for running statistics changes nothing: an InstanceNorm has none.
        b.execute(&[
            BatchNormOp::op(bn, BnPass::Stats { x }),
            BatchNormOp::op(bn, BnPass::Normalize { x, y, running: true }),
        ])
        .unwrap();
        let out = b.read_f32(y.buf).unwrap();
        for (i, want) in [(0, -1.5), (1, 2.5), (4, -1.5), (5, 2.5)] {
            assert!((out[i] - want).abs() < 1e-4, "on {}: y[{i}] = {}, want {want}", b.name(), out[i]);
        }
        assert!([2, 3, 6, 7].iter().all(|&i| out[i].is_nan()), "on {}: wrote outside the slice: {out:?}", b.name());
    }
}
