//! MaxUp's worst-copy selection and its one-pass worst-copy loss against their CPU references,
//! each with a case by hand.

use autojoin::ops::Dest;
use autojoin::ops::augment::consistency::{ViewPredictions, WorstView};
use autojoin::ops::augment::maxup::SelectWorst;
use autojoin::ops::nn::loss::LossKind;
use autojoin::ops::{Backend, DType, View};
use autojoin::perturb::{MAXUP_COPIES, SPEC_WORDS};
use rand::{Rng, SeedableRng};

use crate::harness::{ELEMENTWISE_TOLERANCE, Init, Pair, REDUCTION_TOLERANCE, describe_seed, gpu, seed};

/// Run the selection over `losses` (copy-major) with copy k's specs all words `k * 1000 + i`;
/// returns the chosen words per image.
fn select(backend: &mut Backend, losses: &[f32], batch: usize) -> Vec<u32> {
    let l = backend.alloc(losses.len() + 2, DType::F32, "losses").unwrap();
    backend.write_f32(l, 2, losses).unwrap();
    let copies: Vec<View> = (0..MAXUP_COPIES as usize)
        .map(|k| {
            let id = backend.alloc(batch * SPEC_WORDS, DType::U32, "copy specs").unwrap();
            let words: Vec<u32> = (0..batch * SPEC_WORDS).map(|w| (k * 1000 + w / SPEC_WORDS) as u32).collect();
            backend.write_u32(id, 0, &words).unwrap();
            View::whole(id)
        })
        .collect();
    let chosen = backend.alloc(batch * SPEC_WORDS, DType::U32, "chosen").unwrap();
    backend.write_u32(chosen, 0, &vec![u32::MAX; batch * SPEC_WORDS]).unwrap();
    let op =
        SelectWorst { losses: View::at(l, 2), copies: copies.try_into().unwrap(), chosen: View::whole(chosen), batch };
    backend.execute(&[op.op()]).unwrap();
    backend.read_u32(chosen).unwrap()
}

#[test]
fn the_worst_copy_is_chosen_on_gpu_as_on_cpu() {
    let s = seed(4242);
    let batch = 301;
    let mut rng = rand::rngs::StdRng::seed_from_u64(s);
    let mut losses: Vec<f32> = (0..MAXUP_COPIES as usize * batch).map(|_| rng.random_range(0.0..3.0)).collect();
    losses[batch + 5] = losses[5]; // a tie between copies 0 and 1: the first wins
    let cpu = select(&mut Backend::cpu(), &losses, batch);
    let gpu = select(&mut Backend::gpu(gpu()).unwrap(), &losses, batch);
    assert_eq!(cpu, gpu, "{}", describe_seed(s));
    for i in 0..batch {
        let copy = cpu[i * SPEC_WORDS] as usize / 1000;
        let best = (0..MAXUP_COPIES as usize).map(|k| losses[k * batch + i]).fold(f32::MIN, f32::max);
        assert_eq!(losses[copy * batch + i], best, "image {i} chose copy {copy}");
        assert!(cpu[i * SPEC_WORDS..(i + 1) * SPEC_WORDS].iter().all(|&w| w == (copy * 1000 + i) as u32));
    }
}

/// Two images, four copies: losses [0.1, 0.9, 0.4, 0.2] and [0.7, 0.7, 0.3, 0.8] pick copies 1
/// and 3.
#[test]
fn a_selection_worked_by_hand() {
    let losses = [0.1, 0.7, 0.9, 0.7, 0.4, 0.3, 0.2, 0.8];
    for mut backend in [Backend::cpu(), Backend::gpu(gpu()).unwrap()] {
        let chosen = select(&mut backend, &losses, 2);
        assert_eq!((chosen[0], chosen[SPEC_WORDS]), (1000, 3001), "on {}", backend.name());
    }
}

fn worst_view(p: &Pair, kind: LossKind, samples: usize, views: usize, accumulate: bool) -> WorstView {
    let grad = Some(Dest { view: p.at("grad", 2), accumulate });
    let on = ViewPredictions {
        kind,
        pred: p.at("pred", 1),
        target: p.view("target"),
        samples,
        views,
        weight: 1.5,
        grad,
        grad_scale: None,
    };
    WorstView { on, value: p.at("value", 1), accumulate_value: accumulate }
}

/// GPU = CPU for both losses, 1 to 4 copies, odd batches, overwriting (into NaN) and adding.
#[test]
fn the_worst_copy_loss_matches_the_cpu() {
    for (t, kind) in [LossKind::Mse, LossKind::L1].into_iter().enumerate() {
        for (samples, views) in [(1, 1), (7, 3), (301, 4), (33, 2)] {
            for accumulate in [false, true] {
                let r = Init::Random(-2.0, 2.0);
                let out = if accumulate { r } else { Init::Output };
                let n = samples * views;
                let p = Pair::new(
                    seed(77 + (t * 1000 + n) as u64 + accumulate as u64),
                    &[("pred", n + 1, r), ("target", samples, r), ("grad", n + 2, out), ("value", 2, out)],
                );
                p.run(&[worst_view(&p, kind, samples, views, accumulate).op()]);
                let what = format!("{kind:?} B={samples} K={views} accumulate={accumulate}");
                p.assert_close("grad", 2..n + 2, ELEMENTWISE_TOLERANCE, &format!("{what} gradient"));
                p.assert_close("value", 1..2, REDUCTION_TOLERANCE, &format!("{what} value"));
            }
        }
    }
}

/// Two images, three copies, labels [0, 1]: predictions [0.5, -2, 1] and [1, 1.5, 4] (MSE terms
/// 0.25, 4, 1 and 0, 0.25, 9) pick copies 1 and 2; the loss is 1.5 * (4 + 9) / 2 and only those
/// copies take a gradient, 1.5 * 2d / 2: -3 and 4.5. With L1 the same copies win (|d| 2 and 3):
/// 1.5 * 5 / 2, slopes -0.75 and 0.75.
#[test]
fn a_worst_copy_loss_worked_by_hand() {
    let pred = [0.5, 1.0, -2.0, 1.5, 1.0, 4.0];
    let cases = [
        (LossKind::Mse, 9.75, [0.0, 0.0, -3.0, 0.0, 0.0, 4.5]),
        (LossKind::L1, 3.75, [0.0, 0.0, -0.75, 0.0, 0.0, 0.75]),
    ];
    for (kind, value, grad) in cases {
        for mut b in [Backend::cpu(), Backend::gpu(gpu()).unwrap()] {
            let ids: Vec<_> = [6, 2, 6, 1].iter().map(|&n| b.alloc(n, DType::F32, "worst view").unwrap()).collect();
            b.write_f32(ids[0], 0, &pred).unwrap();
            b.write_f32(ids[1], 0, &[0.0, 1.0]).unwrap();
            b.write_f32(ids[2], 0, &[f32::NAN; 6]).unwrap();
            let (pred, target, into) =
                (View::whole(ids[0]), View::whole(ids[1]), Some(Dest { view: View::whole(ids[2]), accumulate: false }));
            let on =
                ViewPredictions { kind, pred, target, samples: 2, views: 3, weight: 1.5, grad: into, grad_scale: None };
            let op = WorstView { on, value: View::whole(ids[3]), accumulate_value: false };
            b.execute(&[op.op()]).unwrap();
            let got = b.read_f32(ids[3]).unwrap()[0];
            assert!((got - value).abs() <= 1e-5 * value, "{kind:?} on {}: loss {got}, want {value}", b.name());
            assert_eq!(b.read_f32(ids[2]).unwrap(), grad, "{kind:?} on {}: gradient", b.name());
        }
    }
}
