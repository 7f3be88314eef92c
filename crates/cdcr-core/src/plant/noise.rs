//! Seeded Gaussian noise for the simulated sensors, portable bit for bit: the swarms' xoshiro256++
//! stream ([`SwarmRng`]) through the Box–Muller transform with [`libm`].

use core::f64::consts::TAU;

use crate::solver::rng::SwarmRng;

/// Spreads a seed over independent streams: one per noise source, so that changing one source
/// (say the IMU rate) leaves the draws of the others (the bias) unchanged.
#[must_use]
pub fn stream_seed(seed: u64, stream: u64) -> u64 {
    // SplitMix64 seeding inside `SwarmRng` decorrelates nearby seeds; the odd multiplier keeps
    // the streams of one seed distinct.
    seed ^ stream.wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

/// Standard normal numbers by Box–Muller: two uniforms give two independent normals; the second
/// is kept for the next call.
#[derive(Clone, Debug)]
pub struct GaussianNoise {
    rng: SwarmRng,
    spare: Option<f64>,
}

impl GaussianNoise {
    /// A generator for `stream` of `seed` (see [`stream_seed`]).
    #[must_use]
    pub fn new(seed: u64, stream: u64) -> Self {
        Self {
            rng: SwarmRng::from_seed(stream_seed(seed, stream)),
            spare: None,
        }
    }

    /// One draw of `N(0, 1)`.
    pub fn standard(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        let (a, b) = self.rng.unit_pair();
        // a ∈ [0, 1) → u ∈ (0, 1]: the logarithm stays finite (|z| ≤ 6.7).
        let radius = (-2.0 * libm::log(1.0 - a)).sqrt();
        let angle = TAU * b;
        self.spare = Some(radius * libm::sin(angle));
        radius * libm::cos(angle)
    }

    /// One draw of `N(0, σ²)`; no draw at all for `σ = 0`.
    pub fn sample(&mut self, sigma: f64) -> f64 {
        if sigma == 0.0 {
            0.0
        } else {
            sigma * self.standard()
        }
    }

    /// A uniform number on `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.rng.between(lo, hi)
    }
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;

    #[test]
    fn moments_are_standard_normal() {
        let mut noise = GaussianNoise::new(11, 0);
        let n = 200_000;
        let (mut sum, mut sum2, mut sum4) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let z = noise.standard();
            sum += z;
            sum2 += z * z;
            sum4 += z * z * z * z;
        }
        let n = f64::from(n);
        assert!((sum / n).abs() < 0.01);
        assert!((sum2 / n - 1.0).abs() < 0.01);
        assert!((sum4 / n - 3.0).abs() < 0.05);
    }

    #[test]
    fn streams_are_fixed_by_seed_and_distinct() {
        let draw = |seed, stream| {
            let mut g = GaussianNoise::new(seed, stream);
            (0..4).map(|_| g.standard()).collect::<Vec<_>>()
        };
        assert_eq!(draw(5, 1), draw(5, 1));
        assert_ne!(draw(5, 1), draw(5, 2));
        assert_ne!(draw(5, 1), draw(6, 1));
        let mut g = GaussianNoise::new(5, 1);
        assert_eq!(g.sample(0.0), 0.0);
    }
}
