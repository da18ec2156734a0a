//! MaxUp's worst-copy selection against its CPU reference and a case by hand.

use autojoin::ops::maxup::SelectWorst;
use autojoin::ops::{Backend, DType, View};
use autojoin::perturb::{MAXUP_COPIES, SPEC_WORDS};
use rand::{Rng, SeedableRng};

use crate::harness::{describe_seed, gpu, seed};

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
