//! The dynamic loss scale of half-precision training (`ops/nn/loss_scale.rs`): a session whose
//! scale overflows backs off, on both backends alike.

use crate::harness::{gpu, halves_here};
use autojoin::data::synthetic;
use autojoin::frame;
use autojoin::graph::Precision;
use autojoin::models::{Backbone, Objective, Session};
use autojoin::ops::Backend;
use autojoin::ops::nn::adam::AdamConfig;
use autojoin::ops::nn::loss::LossKind;

/// A half-precision session whose loss scale starts at 2^24: the steering gradient (10/8 per
/// image, times 2^24) overflows the head's half gradients, so the first steps are skipped
/// (parameters unchanged) and the scale halves each time until a step goes through; the CPU
/// reference skips the same steps.
#[test]
fn half_precision_training_backs_off_an_overflowing_scale() {
    if !halves_here("half_precision_training_backs_off_an_overflowing_scale") {
        return;
    }
    use autojoin::ops::nn::loss_scale::State;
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
