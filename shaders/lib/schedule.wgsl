// What the schedule passes share: the schedule buffer's layout (`perturb::Schedule::words`),
// the counter streams, and AugMix's per-image counter indices (`perturb::augmix_*`).
// Read from storage, not a uniform: the host rewrites step (and epoch, c) between steps.
struct Schedule {
    seed: u32,
    epoch: u32,
    step: u32,
    batch: u32,
    ops: u32,          // how many ops are enabled (at most 20), listed in `enabled`
    mode: u32,         // bit 0: pick ops at random instead of the fixed 15-cycle (--no-fs);
                       // bit 1: draw intensities from the five Single levels (--no-ri)
    lo: f32,
    hi: f32,
    enabled: array<u32, 20>,
}

const STREAM_PERMUTATION: u32 = 0x7065726du;
const STREAM_INTENSITY: u32 = 0x696e7473u;
const STREAM_NOISE: u32 = 0x6e6f6973u;
const STREAM_MAXUP: u32 = 0x6d617875u;
const STREAM_AUGMIX: u32 = 0x61756778u;
const STREAM_FUSE: u32 = 0x66757365u;

// AugMix: 2 mixed images x 3 chains x depth 3 op slots, then each chain's depth, each mixed
// image's m, and each chain's Dirichlet draw, at g * 32 + index.
const AUGMIX_KEYS_PER_IMAGE: u32 = 32u;
const AUGMIX_DEPTH: u32 = 3u;
const AUGMIX_WIDTH: u32 = 3u;
const AUGMIX_DEPTH_KEYS: u32 = 18u;
const AUGMIX_MIX_KEYS: u32 = 24u;
const AUGMIX_WEIGHT_KEYS: u32 = 26u;

fn augmix_key(seed: u32, epoch: u32, g: u32, k: u32) -> u32 {
    return rng_key(seed, STREAM_AUGMIX ^ epoch, g * AUGMIX_KEYS_PER_IMAGE + k);
}
