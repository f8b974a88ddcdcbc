//! A small counter-based generator, so that initialisation and dropout are reproducible.

/// SplitMix64 (Steele, Lea and Flood, OOPSLA 2014): a bijective mix of a 64-bit counter.
pub(crate) fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A uniform sample in [0, 1) from element `i` of `stream`, with 24 bits of resolution.
pub(crate) fn uniform(stream: u64, i: u64) -> f32 {
    (splitmix64(stream.wrapping_add(i)) >> 40) as f32 / (1u64 << 24) as f32
}

/// A standard normal sample from element `i` of `stream` (Box–Muller on two 53-bit uniforms).
pub(crate) fn normal(stream: u64, i: u64) -> f32 {
    let bits =
        |j: u64| (splitmix64(stream.wrapping_add(2 * i + j)) >> 11) as f64 / (1u64 << 53) as f64;
    let u1 = 1.0 - bits(0);
    let u2 = bits(1);
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// A stream id from a seed and a name (FNV-1a of the name, mixed with the seed).
pub(crate) fn stream_for(seed: u64, name: &str) -> u64 {
    let hash = name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    });
    splitmix64(seed ^ hash)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_samples_have_unit_variance() {
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|i| f64::from(normal(7, i))).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "mean {mean} var {var}"
        );
    }
}
