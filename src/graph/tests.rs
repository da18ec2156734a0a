//! The autograd against finite differences, fusion against separate nodes, and the checks a
//! graph makes before it allocates.

use super::*;
use crate::ops::nn::activation::Kind;
use crate::ops::nn::elementwise::Elementwise;
use crate::ops::nn::loss::LossKind;
use crate::ops::{BufId, Dest, Op, View};

/// A small graph with every layer kind, layers with and without bias, a fan-out (z feeds
/// two branches), a residual add, and two losses: the autograd's parameter and input
/// gradients against central finite differences.
#[test]
fn autograd_matches_finite_differences() {
    let mut g = Graph::new(2);
    let x = g.input("x", &[2, 6, 7]);
    let label = g.input("label", &[1]);
    let target = g.input("target", &[18]);
    g.want_grad(x);
    let h = g.conv2d("conv", x, 3, [3, 3], 2, [1, 0, 0, 1], Bias::Yes).unwrap();
    let h = g.activation(Kind::Elu, h);
    let n = g.sample_len(h);
    let h = g.reshape(h, &[n]).unwrap();
    let z = g.linear("fc", h, 4, Bias::Yes);
    let z = g.activation(Kind::Elu, z);
    let skip = g.linear("skip", z, 4, Bias::No);
    let z = g.add("residual", z, skip).unwrap();
    let angle = g.linear("head", z, 1, Bias::Yes);
    let d = g.linear("dec", z, 2 * 2 * 3, Bias::No);
    let d = g.activation(Kind::Relu, d);
    let d = g.reshape(d, &[2, 2, 3]).unwrap();
    let d = g.conv_transpose2d("deconv", d, 1, [3, 3], 2, [1, 1], [0, 1], Bias::Yes).unwrap();
    let recon = g.activation(Kind::Sigmoid, d);
    assert_eq!(g.shape(recon), &[1, 3, 6]);
    let recon = g.reshape(recon, &[18]).unwrap();
    g.loss("mse", LossKind::Mse, 2.0, recon, target).unwrap();
    g.loss("l1", LossKind::L1, 0.5, angle, label).unwrap();

    let mut backend = Backend::cpu();
    let built = g.build(&mut backend, 7).unwrap();
    let wave = |n: usize, s: f32| (0..n).map(|i| ((i as f32 + 1.0) * s).sin()).collect::<Vec<f32>>();
    let x_len = built.len(x);
    backend.write_f32(built.value(x).buf, 0, &wave(x_len, 0.37)).unwrap();
    backend.write_f32(built.value(label).buf, 0, &[0.3, -0.2]).unwrap();
    let t_len = built.len(target);
    backend
        .write_f32(built.value(target).buf, 0, &wave(t_len, 0.91).iter().map(|v| 0.5 + 0.4 * v).collect::<Vec<_>>())
        .unwrap();

    assert!(built.graph.params.by_name("skip.bias").is_none() && built.graph.params.by_name("dec.bias").is_none());
    let mut ops = built.forward(Mode::Train, true, false);
    ops.extend(built.backward(Mode::Train, true));
    backend.execute(&ops).unwrap();
    let param_grads = backend.read_f32(built.buffers.grads).unwrap();
    let input_grad = backend.read_f32(built.grad(x).unwrap().buf).unwrap();
    let forward = built.forward(Mode::Eval, false, false);
    let loss = |b: &Backend| -> f64 {
        b.execute(&forward).unwrap();
        b.read_f32(built.buffers.losses).unwrap().iter().map(|&v| v as f64).sum()
    };
    let mut check = |buf: BufId, analytic: &[f32], what: &str| {
        let numeric = crate::ops::numeric_gradient(&mut backend, buf, 1e-2, &loss).unwrap();
        for (i, (&a, n)) in analytic.iter().zip(numeric).enumerate() {
            let a = a as f64;
            assert!((n - a).abs() <= 2e-3 + 2e-2 * a.abs(), "{what}[{i}]: analytic {a} numeric {n}");
        }
    };
    check(built.buffers.params, &param_grads, "parameter gradient");
    check(built.value(x).buf, &input_grad, "input gradient");
}

/// A part runs only the nodes its targets need: the forward pass of a head from given
/// features computes what the whole pass computes there; its backward pass gives the head's
/// parameters the whole pass's gradients, stops at the features (no gradient into the
/// layers below, whose parameters get zero) and leaves the other loss's slot alone.
#[test]
fn a_part_runs_and_differentiates_only_what_its_targets_need() {
    let mut g = Graph::new(3);
    let x = g.input("x", &[5]);
    let label = g.input("label", &[1]);
    let h = g.linear("below", x, 4, Bias::Yes);
    let f = g.activation(Kind::Elu, h);
    let angle = g.linear("head", f, 1, Bias::Yes);
    let loss = g.loss("task", LossKind::Mse, 1.0, angle, label).unwrap();
    let other = g.linear("other", x, 1, Bias::No);
    g.loss("other", LossKind::Mse, 1.0, other, label).unwrap();
    let mut backend = Backend::cpu();
    let built = g.build(&mut backend, 3).unwrap();
    let xs: Vec<f32> = (0..15).map(|i| (i as f32 * 0.9).sin()).collect();
    backend.write_f32(built.value(x).buf, 0, &xs).unwrap();
    backend.write_f32(built.value(label).buf, 0, &[2.0, -1.0, 0.5]).unwrap();
    let mut whole = built.forward(Mode::Train, true, false);
    whole.extend(built.backward(Mode::Train, true));
    backend.execute(&whole).unwrap();
    let (grads, losses) =
        (backend.read_f32(built.buffers.grads).unwrap(), backend.read_f32(built.buffers.losses).unwrap());
    let features = backend.read_f32(built.value(f).buf).unwrap();

    backend.write_f32(built.buffers.losses, 0, &[-7.0, -7.0]).unwrap();
    backend.write_f32(built.buffers.grads, 0, &vec![f32::NAN; built.graph.params.total()]).unwrap();
    backend.write_f32(built.value(f).buf, 0, &[0.0; 12]).unwrap();
    let below = Part { from: Vec::new(), to: vec![f] };
    backend.execute(&built.forward_part(&below, Mode::Eval, false, LossSlots::Write)).unwrap();
    assert_eq!(backend.read_f32(built.value(f).buf).unwrap(), features);
    let head = Part { from: vec![f], to: vec![loss] };
    let mut ops = built.forward_part(&head, Mode::Train, true, LossSlots::Write);
    ops.extend(built.backward_part(&head, Mode::Train, true));
    backend.execute(&ops).unwrap();
    assert!(built.grad(h).is_some(), "the layer below takes a gradient in the whole pass");
    let part_losses = backend.read_f32(built.buffers.losses).unwrap();
    assert_eq!(part_losses, [losses[0], -7.0], "the part writes its own loss only");
    let part_grads = backend.read_f32(built.buffers.grads).unwrap();
    for (_, p) in built.graph.params.iter() {
        let got = &part_grads[p.offset..p.offset + p.len];
        if p.name.starts_with("head.") {
            assert_eq!(got, &grads[p.offset..p.offset + p.len], "{}", p.name);
        } else {
            assert!(got.iter().all(|&v| v == 0.0), "{} outside the part gets zero: {got:?}", p.name);
        }
    }
}

/// A tensor over the adapter's binding limit is refused before anything is allocated, by
/// name, size, limit and the largest batch that fits.
#[test]
fn a_tensor_over_the_binding_limit_is_refused_with_the_batch_that_fits() {
    let mut g = Graph::new(30);
    let x = g.input("x", &[10]);
    g.linear("wide", x, 1000, Bias::No);
    let err = g.check_fits(100_000).unwrap_err().to_string();
    assert!(err.contains("wide") && err.contains("[1000]") && err.contains("batch 30"), "{err}");
    assert!(err.contains("largest batch that fits is 25"), "{err}");
    assert!(g.check_fits(120_000).is_ok());
    // Halves take half the bytes, so twice the batch fits.
    let g = g.with_precision(Precision::F16);
    assert!(g.check_fits(60_000).is_ok());
    let err = g.check_fits(50_000).unwrap_err().to_string();
    assert!(err.contains("largest batch that fits is 25"), "{err}");
}

/// A layer that keeps an extra buffer: ReLU that saves its output for the backward pass.
#[derive(Debug)]
struct SavedRelu;

impl Layer for SavedRelu {
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
        let n = cx.output_len();
        vec![
            crate::ops::nn::activation::Activation::forward(Kind::Relu, cx.input(0), cx.output(), n),
            Elementwise::scale(cx.output(), cx.extra(0), n, 1.0),
        ]
    }
    fn backward(&self, cx: &mut Backward<'_>, dy: View, dxs: &[Option<Dest>]) -> Vec<Op> {
        let n = cx.output_len();
        let saved = cx.extra(0);
        dxs[0]
            .map(|Dest { view: dx, accumulate: acc }| {
                crate::ops::nn::activation::Activation::backward(Kind::Relu, saved, dy, dx, n, acc)
            })
            .into_iter()
            .collect()
    }
    fn params(&self) -> Vec<ParamId> {
        Vec::new()
    }
    fn macs(&self, _: usize) -> Macs {
        Macs::default()
    }
    fn extras(&self) -> Vec<Extra> {
        vec![Extra { label: "saved relu output", len: 3 * 5, dtype: DType::F32 }]
    }
}

/// Extra buffers reach the layer in both passes; a per-sample loss writes each sample's
/// share into its output tensor (their mean is the scalar loss); a bias-free layer has no
/// bias parameter.
#[test]
fn extra_buffers_and_per_sample_losses() {
    let mut g = Graph::new(3);
    let x = g.input("x", &[4]);
    let target = g.input("target", &[5]);
    let h = g.linear("fc", x, 5, Bias::No);
    let h = g.push("saved_relu", SavedRelu, vec![h], vec![5]);
    let loss = g.loss_per_sample("mse", LossKind::Mse, 2.0, h, target).unwrap();
    assert_eq!(g.params.len(), 1, "fc.weight only");
    let mut backend = Backend::cpu();
    let built = g.build(&mut backend, 1).unwrap();
    let xs: Vec<f32> = (0..12).map(|i| (i as f32 * 0.7).sin()).collect();
    backend.write_f32(built.value(x).buf, 0, &xs).unwrap();
    let mut ops = built.forward(Mode::Train, true, false);
    ops.extend(built.backward(Mode::Train, true));
    backend.execute(&ops).unwrap();
    let y = backend.read_f32(built.value(h).buf).unwrap();
    let saved = backend.read_f32(built.extras[built.graph.nodes.len() - 2][0]).unwrap();
    assert_eq!(y, saved, "the forward pass filled the extra buffer");
    let per_sample = backend.read_f32(built.value(loss).buf).unwrap();
    for (s, value) in per_sample.iter().enumerate() {
        let expected = 2.0 * y[s * 5..(s + 1) * 5].iter().map(|v| v * v).sum::<f32>() / 5.0;
        assert!((value - expected).abs() <= 1e-6 * expected.max(1.0), "sample {s}: {value} vs {expected}");
    }
    let total = backend.read_f32(built.buffers.losses).unwrap()[0];
    let mean = per_sample.iter().sum::<f32>() / 3.0;
    assert!((total - mean).abs() <= 1e-6 * mean.max(1.0), "{total} vs mean of samples {mean}");
    assert!(backend.read_f32(built.buffers.grads).unwrap().iter().any(|&g| g != 0.0), "gradients flowed");
}
