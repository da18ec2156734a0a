// The AutoJoin training schedule, on the GPU so that a step uploads only a few scalars: image
// g of the epoch's stream (g = step * batch + i) gets op M[g mod n], where M is a permutation
// of the n enabled ops drawn afresh for every block of n images, at an intensity uniform in [lo, hi)
// (hi = c, the curriculum level). Each op's intensity becomes a Spec as `perturb::Perturbation::spec`
// does on the CPU. Ops are numbered as `perturb::Perturbation::ALL`.
// What this pass draws (`perturb::Draw::words`): kind 0 the schedule's op and intensity, 1 MaxUp
// copy `index`, 2 AugMix op slot `index`.
struct Draw {
    kind: u32,
    index: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> draw: Draw;
@group(0) @binding(1) var<storage, read> sc: Schedule;
@group(0) @binding(2) var<storage, read_write> specs: array<Spec>;

const MAXUP_TRIES: u32 = 16u;

fn enabled_op(i: u32) -> u32 { return sc.enabled[i]; }

// Position g mod n of a Fisher-Yates shuffle of 0..n-1 keyed by the block of g (16 counter
// indices per block for up to 16 ops, as runs of the paper's 15 always drew; 32 beyond).
fn shuffled(g: u32, n: u32) -> u32 {
    var perm: array<u32, 20>;
    for (var i = 0u; i < n; i++) { perm[i] = i; }
    let block = g / n;
    let stride = select(16u, 32u, n > 16u);
    for (var i = n - 1u; i > 0u; i--) {
        let r = rng_key(sc.seed, STREAM_PERMUTATION ^ sc.epoch, block * stride + i);
        let j = r % (i + 1u);
        let t = perm[i];
        perm[i] = perm[j];
        perm[j] = t;
    }
    return perm[g % n];
}

// Intensities of the five Single-test levels per family, chosen half a step inside the floor()
// of the intensity mapping so that rounding cannot move them (see perturb::LEVELS).
const LEVELS: array<array<f32, 5>, 5> = array<array<f32, 5>, 5>(
    array<f32, 5>(0.02, 0.2, 0.5, 0.65, 1.0),                                        // colour ratios
    array<f32, 5>(0.005, 0.105, 0.305, 0.605, 1.005),                               // blur k 7 .. 107
    array<f32, 5>(0.0, 30.0 / 180.0, 80.0 / 180.0, 130.0 / 180.0, 1.0),             // noise sigma 20 .. 200
    array<f32, 5>(0.5 / 499.0, 9.5 / 499.0, 49.5 / 499.0, 199.5 / 499.0, 499.5 / 499.0), // distortion d 1 .. 500
    array<f32, 5>(0.2, 0.4, 0.6, 0.8, 1.0),                                          // lighting severities 1 .. 5
);

// The intensity giving Single-test level `level` of op `op` (see perturb::Op::levels).
fn level_intensity(op: u32, level: u32) -> f32 {
    let family = select(select(select(select(0u, 4u, op >= 15u), 3u, op == 14u), 1u, op == 13u), 2u, op == 12u);
    return LEVELS[family][level];
}

fn channel_spec(sp: ptr<function, Spec>, channel: u32, amount: f32, goal: f32) {
    switch channel {
        case 0u: { (*sp).amount_r = amount; (*sp).target_r = goal; }
        case 1u: { (*sp).amount_g = amount; (*sp).target_g = goal; }
        case 2u: { (*sp).amount_b = amount; (*sp).target_b = goal; }
        case 3u: { (*sp).amount_h = amount; (*sp).target_h = goal; }
        case 4u: { (*sp).amount_s = amount; (*sp).target_s = goal; }
        default: { (*sp).amount_v = amount; (*sp).target_v = goal; }
    }
}

fn identity_spec(noise_key: u32) -> Spec {
    return Spec(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1u, 0.0, 0.0, noise_key, 0u, 0.0);
}

// Ops 0..11 are (R, G, B, H, S, V) x (darker, lighter); 12 noise, 13 blur, 14 distortion;
// 15..18 shadow, glare, night, over-exposure (light kinds 1..4).
fn op_spec(op: u32, c: f32, noise_key: u32) -> Spec {
    var sp = identity_spec(noise_key);
    if op < 12u {
        let channel = op / 2u;
        let lighter = op % 2u == 1u;
        // Darker moves towards 0 (10 for V: no black images), lighter towards 255 (179 for H).
        let dark = select(0.0, 10.0, channel == 5u);
        let light = select(255.0, 179.0, channel == 3u);
        channel_spec(&sp, channel, c, select(dark, light, lighter));
    } else if op == 12u {
        sp.noise_sigma = 20.0 + 180.0 * c;
    } else if op == 13u {
        let k = u32(floor(7.0 + 100.0 * c));
        sp.blur_k = k | 1u;
    } else if op == 14u {
        sp.distort = floor(1.0 + 499.0 * c);
    } else {
        sp.light = op - 14u;
        sp.light_level = c;
    }
    return sp;
}

override WG: u32 = 64u;

fn single_case_spec(drawn: u32, noise_key: u32) -> Spec {
    let op = enabled_op(drawn / 5u);
    return op_spec(op, level_intensity(op, drawn % 5u), noise_key);
}

// AugMix op `slot` of image g: the identity past its chain's depth U{1, 2, 3}, else a Single
// case uniform over the enabled ops' cases.
fn augmix_spec(g: u32, slot: u32) -> Spec {
    let chain = slot / AUGMIX_DEPTH;
    let depth = 1u + pcg_hash(augmix_key(sc.seed, sc.epoch, g, AUGMIX_DEPTH_KEYS + chain)) % AUGMIX_DEPTH;
    if slot % AUGMIX_DEPTH >= depth {
        return identity_spec(0u);
    }
    let drawn = pcg_hash(augmix_key(sc.seed, sc.epoch, g, slot)) % (5u * sc.ops);
    return single_case_spec(drawn, rng_key(sc.seed, STREAM_NOISE ^ sc.epoch, g * AUGMIX_KEYS_PER_IMAGE + slot));
}

// MaxUp: the Single case (op slot * 5 + level) of copy `copy` of image g, distinct from the
// image's earlier copies: copies 0..=copy drawn in turn, each re-drawn while it repeats one.
fn maxup_case(g: u32, copy: u32, cases: u32) -> u32 {
    var chosen: array<u32, 4>;
    for (var t = 0u; t <= copy; t++) {
        var c = 0u;
        for (var a = 0u; a < MAXUP_TRIES; a++) {
            c = pcg_hash(rng_key(sc.seed, STREAM_MAXUP ^ sc.epoch, (g * 4u + t) * 16u + a)) % cases;
            var fresh = true;
            for (var u = 0u; u < t; u++) {
                if chosen[u] == c { fresh = false; }
            }
            if fresh { break; }
        }
        chosen[t] = c;
    }
    return chosen[copy];
}

@compute @workgroup_size(WG)
fn perturb_schedule(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if i >= sc.batch { return; }
    let g = sc.step * sc.batch + i;
    if draw.kind == 1u {
        let copy = draw.index;
        specs[i] = single_case_spec(maxup_case(g, copy, 5u * sc.ops), rng_key(sc.seed, STREAM_NOISE ^ sc.epoch, g * 4u + copy));
        return;
    }
    if draw.kind == 2u {
        specs[i] = augmix_spec(g, draw.index);
        return;
    }
    let key = rng_key(sc.seed, STREAM_INTENSITY ^ sc.epoch, g);
    var slot: u32;
    if (sc.mode & 1u) != 0u {
        slot = pcg_hash(key ^ STREAM_PERMUTATION) % sc.ops;
    } else {
        slot = shuffled(g, sc.ops);
    }
    let op = enabled_op(slot);
    var c: f32;
    if (sc.mode & 2u) != 0u {
        c = level_intensity(op, pcg_hash(key) % 5u);
    } else {
        c = sc.lo + (sc.hi - sc.lo) * rng_uniform(key);
    }
    specs[i] = op_spec(op, c, rng_key(sc.seed, STREAM_NOISE ^ sc.epoch, g));
}
