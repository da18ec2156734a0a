// Counter-based random numbers: a PCG hash (O'Neill's PCG-RXS-M-XS 32) of a key built from
// (seed, stream, index). Stateless, so every invocation draws its own numbers in any order, and
// the Rust twin (`perturb::rng`) gives the same bits on the CPU.
fn pcg_hash(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

fn rng_key(seed: u32, stream: u32, index: u32) -> u32 {
    return pcg_hash(seed ^ pcg_hash(stream ^ pcg_hash(index)));
}

// Uniform in [0, 1) with 24 bits.
fn rng_uniform(key: u32) -> f32 {
    return f32(key >> 8u) * (1.0 / 16777216.0);
}

// Standard normal by Box-Muller from two draws of `key`'s sequence.
fn rng_gaussian(key: u32) -> f32 {
    let u1 = 1.0 - rng_uniform(pcg_hash(key));   // (0, 1]: log stays finite
    let u2 = rng_uniform(pcg_hash(key ^ 0x9e3779b9u));
    return sqrt(-2.0 * log(u1)) * cos(6.283185307179586 * u2);
}
