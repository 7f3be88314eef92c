//! Portable random numbers for the swarms: xoshiro256++ (its output is fixed by its
//! specification, unlike `rand`'s `SmallRng`), turned into floats by bit arithmetic only, and a
//! table-driven logarithm built from basic operations, so a seed gives the same stream on every
//! platform.

use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// `2⁻³²`.
const UNIT32: f64 = 1.0 / 4_294_967_296.0;
/// `2⁻³¹`.
const UNIT31: f64 = 1.0 / 2_147_483_648.0;
/// `2⁻³⁰`.
const UNIT30: f64 = 1.0 / 1_073_741_824.0;

/// The swarms' random number generator.
///
/// Each 64-bit draw is split into two 32-bit uniforms: a swarm needs many numbers of modest
/// resolution, and 2⁻³² is far below any distance a particle moves at these budgets.
#[derive(Clone, Debug)]
pub struct SwarmRng(Xoshiro256PlusPlus);

impl SwarmRng {
    /// A generator from a 64-bit seed (expanded by SplitMix64, as xoshiro's authors advise).
    #[must_use]
    pub fn from_seed(seed: u64) -> Self {
        Self(Xoshiro256PlusPlus::seed_from_u64(seed))
    }

    /// The next raw 64 bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Two independent uniforms on `[0, 1)`.
    #[inline]
    pub fn unit_pair(&mut self) -> (f64, f64) {
        let raw = self.0.next_u64();
        (
            f64::from((raw >> 32) as u32) * UNIT32,
            f64::from(raw as u32) * UNIT32,
        )
    }

    /// A uniform `σ` on `[0, 1)` (31 bits), an independent uniform `u` on `(0, 1]` (30 bits, so
    /// `ln u` is finite) and an independent fair coin: the three numbers QPSO draws per dimension
    /// (eqs 27–28).
    #[inline]
    pub fn qpso_triple(&mut self) -> (f64, f64, bool) {
        Self::qpso_triple_from(self.0.next_u64())
    }

    /// [`qpso_triple`](Self::qpso_triple) from a raw draw.
    #[inline]
    #[must_use]
    pub fn qpso_triple_from(raw: u64) -> (f64, f64, bool) {
        // Signed 32-bit integers convert to floats in one vector instruction; unsigned do not.
        #[allow(clippy::cast_possible_truncation, clippy::cast_possible_wrap)]
        let sigma = f64::from((raw >> 33) as i32) * UNIT31;
        #[allow(clippy::cast_possible_truncation, clippy::cast_possible_wrap)]
        let u = f64::from(((raw as u32 >> 2) + 1) as i32) * UNIT30;
        (sigma, u, raw & 1 == 1)
    }

    /// Uniform on `[lo, hi)`.
    #[inline]
    pub fn between(&mut self, lo: f64, hi: f64) -> f64 {
        #[allow(clippy::cast_precision_loss)]
        let unit = (self.0.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0);
        lo + (hi - lo) * unit
    }
}

/// The natural logarithm of positive normal numbers in basic IEEE operations only, so it
/// gives the same bits on every platform, and without tables or branches, so a loop of them
/// vectorises. With `x = m·2ᵉ`, `m ∈ [√½, √2)` and `s = (m − 1)/(m + 1)`,
/// `ln x = e·ln 2 + 2·atanh s = e·ln 2 + 2s·(1 + s²/3 + s⁴/5 + … + s²⁰/21)`, truncated where the
/// next term falls below 1e-16 relative (`|s| ≤ 0.1716`).
#[derive(Clone, Copy, Debug, Default)]
pub struct NaturalLog;

impl NaturalLog {
    /// `ln x` for a positive normal `x` (the caller guarantees it: QPSO's `u ∈ [2⁻³⁰, 1]`).
    #[inline]
    #[must_use]
    pub fn ln(self, x: f64) -> f64 {
        const LN2: f64 = core::f64::consts::LN_2;
        const SQRT2_MANTISSA: u64 = 0x0006_a09e_667f_3bcd; // mantissa bits of √2
        let bits = x.to_bits();
        let mantissa_bits = bits & 0x000f_ffff_ffff_ffff;
        // m ≥ √2 moves down an octave: m/2 ∈ [√½, 1), e + 1.
        let high = u64::from(mantissa_bits >= SQRT2_MANTISSA);
        #[allow(clippy::cast_possible_wrap, clippy::cast_possible_truncation)]
        let exponent = (((bits >> 52) & 0x7ff) + high) as i32 - 1023;
        let m = f64::from_bits(mantissa_bits | ((0x3ff - high) << 52));
        let s = (m - 1.0) / (m + 1.0);
        let z = s * s;
        let series = 1.0
            + z * (1.0 / 3.0
                + z * (1.0 / 5.0
                    + z * (1.0 / 7.0
                        + z * (1.0 / 9.0
                            + z * (1.0 / 11.0
                                + z * (1.0 / 13.0
                                    + z * (1.0 / 15.0
                                        + z * (1.0 / 17.0
                                            + z * (1.0 / 19.0 + z * (1.0 / 21.0))))))))));
        f64::from(exponent) * LN2 + 2.0 * s * series
    }
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;

    #[test]
    fn stream_is_fixed_by_the_seed() {
        // Pinned: a change here changes every swarm run of every shared experiment.
        let mut rng = SwarmRng::from_seed(42);
        let first: Vec<u64> = (0..3).map(|_| rng.next_u64()).collect();
        assert_eq!(first, PINNED);
        let mut other = SwarmRng::from_seed(43);
        assert_ne!(first[0], other.next_u64());
    }

    const PINNED: [u64; 3] = [
        15_021_278_609_987_233_951,
        5_881_210_131_331_364_753,
        18_149_643_915_985_481_100,
    ];

    #[test]
    fn ranges_hold_and_coin_is_fair() {
        let mut rng = SwarmRng::from_seed(7);
        let mut heads = 0u32;
        let mut sum = 0.0;
        for _ in 0..100_000 {
            let (a, b) = rng.unit_pair();
            assert!((0.0..1.0).contains(&a) && (0.0..1.0).contains(&b));
            let (sigma, u, coin) = rng.qpso_triple();
            assert!((0.0..1.0).contains(&sigma));
            assert!(u > 0.0 && u <= 1.0);
            heads += u32::from(coin);
            sum += a + b + sigma;
            let x = rng.between(-2.0, 3.0);
            assert!((-2.0..3.0).contains(&x));
        }
        assert!((f64::from(heads) / 100_000.0 - 0.5).abs() < 0.01);
        assert!((sum / 300_000.0 - 0.5).abs() < 0.01);
    }

    #[test]
    fn table_logarithm_matches_libm() {
        let log = NaturalLog;
        let mut rng = SwarmRng::from_seed(3);
        let mut worst: f64 = 0.0;
        for _ in 0..200_000 {
            let (_, u, _) = rng.qpso_triple();
            let exact = libm::log(u);
            worst = worst.max((log.ln(u) - exact).abs() / exact.abs().max(1.0));
        }
        for x in [
            1.0,
            0.5,
            0.75,
            1.0 - 1e-9,
            UNIT30,
            1e-300,
            3.0,
            1e10,
            core::f64::consts::SQRT_2,
            core::f64::consts::FRAC_1_SQRT_2,
        ] {
            let exact = libm::log(x);
            worst = worst.max((log.ln(x) - exact).abs() / exact.abs().max(1.0));
        }
        assert!(worst < 2e-15, "worst relative error {worst:e}");
        assert!(log.ln(1.0).abs() < 1e-15);
    }
}
