//! VisualBackProp's channel mean, spread and normalisation against their CPU references at odd
//! sizes and offsets, with a case of each by hand.

use autojoin::ops::saliency::vbp::{ChannelMean, Normalize, Spread, Window};
use autojoin::ops::{DType, View};

use crate::harness::{
    ELEMENTWISE_TOLERANCE, HALF_TOLERANCE, Init, Pair, REDUCTION_TOLERANCE, backends, halves_here, seed,
};

/// Feature maps of either element type, offset by 3, averaged into a NaN-poisoned output at
/// offset 2: the positive parts' mean per position.
#[test]
fn channel_means_match_the_cpu() {
    let halves = halves_here("channel_means_match_the_cpu");
    for (t, dtype) in [DType::F32, DType::F16].into_iter().enumerate().filter(|&(_, d)| d == DType::F32 || halves) {
        for (batch, channels, plane) in [(1, 1, 1), (3, 7, 13 * 9), (2, 64, 18), (5, 24, 31 * 98)] {
            let (n, m) = (batch * channels * plane, batch * plane);
            let p = Pair::typed(
                seed(900 + t as u64 * 10_000 + n as u64),
                &[("x", n + 3, Init::Random(-1.0, 2.0), dtype), ("out", m + 2, Init::Output, DType::F32)],
            );
            p.run(&[ChannelMean { x: p.at("x", 3), out: p.at("out", 2), batch, channels, plane }.op()]);
            let tolerance = if dtype == DType::F16 { HALF_TOLERANCE } else { REDUCTION_TOLERANCE };
            p.assert_close("out", 2..m + 2, tolerance, &format!("{dtype:?} B={batch} C={channels} P={plane}"));
        }
    }
}

/// The windows between PilotNet's and ResNet-50's maps (valid 3x3 and 5x5 stride-2 convs, a
/// padded 3x3 stride-2 conv, the 7x7 stem onto the frame), with and without the shallower map.
#[test]
fn spreads_match_the_cpu() {
    let window = |k: usize, s: usize, p: usize| Window { kernel: [k, k], stride: [s, s], padding: [p, p] };
    let cases = [
        ([1, 18], [3, 20], window(3, 1, 0)),
        ([5, 22], [14, 47], window(5, 2, 0)),
        ([31, 98], [66, 200], window(5, 2, 0)),
        ([3, 7], [5, 13], window(3, 2, 1)),
        ([33, 100], [66, 200], window(7, 2, 3)),
        ([2, 3], [5, 4], Window { kernel: [2, 3], stride: [3, 1], padding: [0, 1] }),
    ];
    for (c, (deep_size, out_size, window)) in cases.into_iter().enumerate() {
        for with_shallow in [false, true] {
            let batch = 3;
            let (d, o) = (batch * deep_size[0] * deep_size[1], batch * out_size[0] * out_size[1]);
            let p = Pair::new(
                seed(950 + c as u64 * 2 + with_shallow as u64),
                &[
                    ("deep", d + 1, Init::Random(0.0, 2.0)),
                    ("shallow", o + 4, Init::Random(0.0, 2.0)),
                    ("out", o + 5, Init::Output),
                ],
            );
            let shallow = with_shallow.then(|| p.at("shallow", 4));
            let spread =
                Spread { deep: p.at("deep", 1), deep_size, shallow, out: p.at("out", 5), out_size, window, batch };
            p.run(&[spread.op()]);
            let what = format!("{deep_size:?} -> {out_size:?} through {window:?}, shallow map {with_shallow}");
            p.assert_close("out", 5..o + 5, REDUCTION_TOLERANCE, &what);
        }
    }
}

/// Maps larger than the workgroup (each thread takes many values) and a flat one.
#[test]
fn normalisation_matches_the_cpu() {
    let (batch, plane) = (3, 66 * 200);
    let mut p = Pair::new(seed(990), &[("map", batch * plane + 7, Init::Random(-3.0, 5.0))]);
    let (map, flat) = (p.buf("map"), vec![0.25; plane]);
    for backend in p.all_mut() {
        backend.write_f32(map, 7 + plane, &flat).unwrap();
    }
    p.run(&[Normalize { map: p.at("map", 7), batch, plane }.op()]);
    p.assert_close("map", 0..batch * plane + 7, ELEMENTWISE_TOLERANCE, "normalised maps");
    let gpu = p.gpu.read_f32(p.buf("map")).unwrap();
    let first = &gpu[7..7 + plane];
    assert!(first.contains(&0.0) && first.contains(&1.0), "the first map spans [0, 1]");
    assert!(gpu[7 + plane..7 + 2 * plane].iter().all(|&v| v == 0.0), "a flat map is all 0");
}

/// Channel mean of [[1, -2], [3, 4]] (2 channels of 2): [(1 + 3) / 2, (0 + 4) / 2] = [2, 2].
/// Spread of [1, 2, 3] through kernel 3, stride 2: position y sums the i with 2i <= y <= 2i + 2,
/// [1, 1, 3, 2, 5, 3, 3], times [1, 0, 1, 1, 2, 1, 0.5]; with padding 1 onto 5 positions
/// (2i - 1 <= y <= 2i + 1): [1, 3, 2, 5, 3]. Normalised, [2, 4, 6] is [0, 0.5, 1].
#[test]
fn the_three_steps_worked_by_hand() {
    let row = |k: usize, s: usize, p: usize| Window { kernel: [1, k], stride: [1, s], padding: [0, p] };
    for mut b in backends() {
        let ids: Vec<_> = [4, 2, 3, 7, 7, 5, 3].iter().map(|&n| b.alloc(n, DType::F32, "by hand").unwrap()).collect();
        let v = |i: usize| View::whole(ids[i]);
        b.write_f32(ids[0], 0, &[1.0, -2.0, 3.0, 4.0]).unwrap();
        b.write_f32(ids[2], 0, &[1.0, 2.0, 3.0]).unwrap();
        b.write_f32(ids[3], 0, &[1.0, 0.0, 1.0, 1.0, 2.0, 1.0, 0.5]).unwrap();
        b.write_f32(ids[6], 0, &[2.0, 4.0, 6.0]).unwrap();
        for (i, n) in [(1, 2), (4, 7), (5, 5)] {
            b.write_f32(ids[i], 0, &vec![f32::NAN; n]).unwrap();
        }
        let spread = |shallow, out, out_len, window| Spread {
            deep: v(2),
            deep_size: [1, 3],
            shallow,
            out,
            out_size: [1, out_len],
            window,
            batch: 1,
        };
        b.execute(&[
            ChannelMean { x: v(0), out: v(1), batch: 1, channels: 2, plane: 2 }.op(),
            spread(Some(v(3)), v(4), 7, row(3, 2, 0)).op(),
            spread(None, v(5), 5, row(3, 2, 1)).op(),
            Normalize { map: v(6), batch: 1, plane: 3 }.op(),
        ])
        .unwrap();
        let name = b.name();
        assert_eq!(b.read_f32(ids[1]).unwrap(), [2.0, 2.0], "channel mean on {name}");
        assert_eq!(b.read_f32(ids[4]).unwrap(), [1.0, 0.0, 3.0, 2.0, 10.0, 3.0, 1.5], "spread on {name}");
        assert_eq!(b.read_f32(ids[5]).unwrap(), [1.0, 3.0, 2.0, 5.0, 3.0], "padded spread on {name}");
        assert_eq!(b.read_f32(ids[6]).unwrap(), [0.0, 0.5, 1.0], "normalised on {name}");
    }
}
