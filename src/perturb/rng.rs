//! The counter-based RNG of `shaders/lib/rng.wgsl`, bit for bit.

pub fn pcg_hash(v: u32) -> u32 {
    let state = v.wrapping_mul(747796405).wrapping_add(2891336453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277803737);
    (word >> 22) ^ word
}

pub fn rng_key(seed: u32, stream: u32, index: u32) -> u32 {
    pcg_hash(seed ^ pcg_hash(stream ^ pcg_hash(index)))
}

/// Uniform in [0, 1) with 24 bits.
pub fn uniform(key: u32) -> f32 {
    (key >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Standard normal by Box-Muller.
pub fn gaussian(key: u32) -> f32 {
    let u1 = 1.0 - uniform(pcg_hash(key));
    let u2 = uniform(pcg_hash(key ^ 0x9e37_79b9));
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

pub const STREAM_PERMUTATION: u32 = 0x7065_726d;
pub const STREAM_INTENSITY: u32 = 0x696e_7473;
pub const STREAM_NOISE: u32 = 0x6e6f_6973;
pub const STREAM_MAXUP: u32 = 0x6d61_7875;
pub const STREAM_AUGMIX: u32 = 0x6175_6778;
pub const STREAM_FUSE: u32 = 0x6675_7365;
pub const STREAM_FLIP: u32 = 0x666c_6970;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_covers_the_unit_interval_evenly() {
        let n = 100_000;
        let values: Vec<f32> = (0..n).map(|i| uniform(rng_key(1, 2, i))).collect();
        assert!(values.iter().all(|&v| (0.0..1.0).contains(&v)));
        let mean = values.iter().sum::<f32>() / n as f32;
        assert!((mean - 0.5).abs() < 0.01, "mean {mean}");
        let mut buckets = [0usize; 10];
        values.iter().for_each(|&v| buckets[(v * 10.0) as usize] += 1);
        assert!(buckets.iter().all(|&b| (9_000..11_000).contains(&b)), "{buckets:?}");
    }

    #[test]
    fn gaussian_has_unit_variance() {
        let n = 100_000;
        let values: Vec<f64> = (0..n).map(|i| gaussian(rng_key(3, 4, i)) as f64).collect();
        let mean = values.iter().sum::<f64>() / n as f64;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.02 && (var - 1.0).abs() < 0.03, "mean {mean} var {var}");
    }
}
