//! Portable random numbers for the swarms: xoshiro256++ (its output is fixed by its
//! specification, unlike `rand`'s `SmallRng`), turned into floats by bit arithmetic only, and
//! logarithms built from basic operations, so a seed gives the same stream on every platform.
//!
//! [`LaneRng`] is what the swarms draw from: four xoshiro256++ streams advanced side by side, so
//! a generation's draws are a loop without a serial dependency that vectorises (two lanes per
//! SSE2 or `simd128` register). [`SwarmRng`] is one such stream, for the simulated sensors' noise
//! and for tests. [`NaturalLog`] is the logarithm in `f64`, [`qpso_draws`] the one QPSO
//! needs, in `f32` over four lanes.

use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};
use wide::u64x4;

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
        Self::unit_pair_from(self.0.next_u64())
    }

    /// [`unit_pair`](Self::unit_pair) from a raw draw: each 32-bit half made a float exactly by
    /// the `2⁵²` trick (a mask, an or and a subtraction, which vectorise where a conversion of
    /// unsigned integers does not).
    #[inline(always)]
    #[must_use]
    pub fn unit_pair_from(raw: u64) -> (f64, f64) {
        let (high, low) = Self::whole_pair_from(raw);
        (high * UNIT32, low * UNIT32)
    }

    /// The two 32-bit halves of a raw draw as whole numbers in `[0, 2³²)`, exactly (the `2⁵²`
    /// trick): [`unit_pair_from`](Self::unit_pair_from) before its scaling by `2⁻³²`. A factor
    /// `c·2⁻³²` times one of them is `c` times the uniform, bit for bit (a power of two scales
    /// exactly), with one multiplication fewer.
    #[inline(always)]
    #[must_use]
    pub fn whole_pair_from(raw: u64) -> (f64, f64) {
        const TWO52: f64 = 4_503_599_627_370_496.0;
        let exact = |half: u64| f64::from_bits(half | 0x4330_0000_0000_0000) - TWO52;
        (exact(raw >> 32), exact(raw & 0xffff_ffff))
    }

    /// `2⁻³²`, the scale of [`whole_pair_from`](Self::whole_pair_from)'s numbers.
    pub const UNIT32: f64 = UNIT32;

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

/// Lanes of [`LaneRng`].
pub const LANES: usize = 4;

/// xoshiro256++'s jump polynomial: a generator jumped by it is 2¹²⁸ draws ahead, so lanes
/// started one jump apart never overlap (Blackman and Vigna, "Scrambled linear pseudorandom
/// number generators", 2021; the constants of their reference `xoshiro256plusplus.c`).
const JUMP: [u64; 4] = [
    0x180e_c6d3_3cfd_0aba,
    0xd5a6_1266_f0c9_392c,
    0xa958_2618_e03f_c9aa,
    0x39ab_dc45_29b1_661c,
];

/// One step of xoshiro256++ on a state `s`: returns the output and advances `s`.
#[inline(always)]
fn xoshiro_step(s: &mut [u64; 4]) -> u64 {
    let out = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
    let t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = s[3].rotate_left(45);
    out
}

/// The swarms' generator: [`LANES`] xoshiro256++ streams advanced together, lane `j` the stream
/// of `seed` (as [`SwarmRng::from_seed`] seeds it) jumped `j` times. Its output is the lanes
/// interleaved: draw `k` is lane `k mod 4`'s draw `⌊k/4⌋`, however the draws are taken
/// ([`next_u64`](Self::next_u64) one by one or [`fill`](Self::fill) in blocks).
///
/// One stream is a serial chain of dependent operations (≈ 5 cycles a draw); four are four
/// independent chains, advanced as vectors of four 64-bit lanes (`wide::u64x4`: two SSE2 or
/// `simd128` registers, plain integers elsewhere; integer operations, so the same bits on every
/// platform).
#[derive(Clone, Debug)]
pub struct LaneRng {
    /// Word `w` of each lane's state.
    state: [u64x4; 4],
    /// The latest block, of which `used` draws are taken.
    block: [u64; LANES],
    used: usize,
}

/// `x` rotated left by `K` bits in every lane.
#[inline(always)]
fn rotate_left<const K: u32>(x: u64x4) -> u64x4 {
    (x << K) | (x >> (64 - K))
}

/// [`xoshiro_step`] on every lane of `state` (word by word): the lanes' next outputs.
#[inline(always)]
fn advance(state: &mut [u64x4; 4]) -> u64x4 {
    let [s0, s1, s2, s3] = state;
    let out = rotate_left::<23>(*s0 + *s3) + *s0;
    let t = *s1 << 17u32;
    *s2 ^= *s0;
    *s3 ^= *s1;
    *s1 ^= *s2;
    *s0 ^= *s3;
    *s2 ^= t;
    *s3 = rotate_left::<45>(*s3);
    out
}

impl LaneRng {
    /// The generator of `seed`.
    #[must_use]
    pub fn from_seed(seed: u64) -> Self {
        // xoshiro's seeding by SplitMix64 (what `Xoshiro256PlusPlus::seed_from_u64` does).
        let mut mix = rand_xoshiro::SplitMix64::seed_from_u64(seed);
        let mut lane = [0u64; 4];
        for word in &mut lane {
            *word = mix.next_u64();
        }
        let mut words = [[0u64; LANES]; 4];
        for j in 0..LANES {
            for w in 0..4 {
                words[w][j] = lane[w];
            }
            lane = Self::jumped(lane);
        }
        Self {
            state: words.map(u64x4::from_array),
            block: [0; LANES],
            used: LANES,
        }
    }

    /// `s` jumped 2¹²⁸ draws ahead (the reference implementation's `jump`).
    fn jumped(mut s: [u64; 4]) -> [u64; 4] {
        let mut acc = [0u64; 4];
        for word in JUMP {
            for bit in 0..64 {
                if word & (1u64 << bit) != 0 {
                    for (a, x) in acc.iter_mut().zip(&s) {
                        *a ^= x;
                    }
                }
                xoshiro_step(&mut s);
            }
        }
        acc
    }

    /// Advances every lane once: the next [`LANES`] draws.
    #[inline(always)]
    fn next_block(&mut self) -> [u64; LANES] {
        advance(&mut self.state).to_array()
    }

    /// The next raw 64 bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        if self.used == LANES {
            self.block = self.next_block();
            self.used = 0;
        }
        let out = self.block[self.used];
        self.used += 1;
        out
    }

    /// Fills `out` with the next `out.len()` draws (the same as as many
    /// [`next_u64`](Self::next_u64) calls).
    pub fn fill(&mut self, out: &mut [u64]) {
        let mut rest = out;
        while self.used < LANES && !rest.is_empty() {
            rest[0] = self.block[self.used];
            self.used += 1;
            rest = &mut rest[1..];
        }
        // The lanes' state in locals, so it stays in registers through the loop.
        let mut state = self.state;
        let mut blocks = rest.chunks_exact_mut(LANES);
        for block in &mut blocks {
            block.copy_from_slice(&advance(&mut state).to_array());
        }
        self.state = state;
        for out in blocks.into_remainder() {
            *out = self.next_u64();
        }
    }

    /// Uniform on `[lo, hi)` (53 bits).
    #[inline]
    pub fn between(&mut self, lo: f64, hi: f64) -> f64 {
        #[allow(clippy::cast_precision_loss)]
        let unit = (self.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0);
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
    ///
    /// Written with 64-bit shifts, masks, float compares and selects only (no 64-bit integer
    /// compare or conversion, which SSE2 and WebAssembly's `simd128` lack), so a loop of them
    /// vectorises on both; the exponent becomes a float by the `2⁵²` trick.
    #[inline(always)]
    #[must_use]
    pub fn ln(self, x: f64) -> f64 {
        const LN2: f64 = core::f64::consts::LN_2;
        const TWO52: f64 = 4_503_599_627_370_496.0;
        let bits = x.to_bits();
        // m ∈ [1, 2) and the biased exponent e + 1023 (x > 0: no sign bit), exactly.
        let m = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
        let biased = f64::from_bits((bits >> 52) | 0x4330_0000_0000_0000) - TWO52;
        // m ≥ √2 moves down an octave: m/2 ∈ [√½, 1), e + 1.
        let high = m >= core::f64::consts::SQRT_2;
        let m = if high { 0.5 * m } else { m };
        let exponent = biased + if high { 1.0 } else { 0.0 } - 1023.0;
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
        exponent * LN2 + 2.0 * s * series
    }
}

/// `2⁻²⁴`.
const UNIT24: f32 = 1.0 / 16_777_216.0;

/// `ln u` in `f32` for `u ∈ [2⁻²⁴, 1]`, in basic IEEE single-precision operations (the same bits
/// on every platform), without tables or branches: with `u = m·2ᵉ`, `m ∈ [√½, √2)`,
/// `s = (m − 1)/(m + 1)`, `ln u = e·ln 2 + 2s·(1 + s²/3 + s⁴/5 + s⁶/7 + s⁸/9)`, whose next term is
/// below 3e-9 relative, under `f32`'s rounding (within 3e-7 of `ln u`, relative, in all).
/// `m − 1` is exact (Sterbenz), so `u` near 1 keeps its relative precision.
#[inline(always)]
fn ln_f32(u: f32) -> f32 {
    const LN2: f32 = core::f32::consts::LN_2;
    let bits = u.to_bits();
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    // u > 0: the biased exponent is the top bits, a whole number a conversion makes exact.
    #[allow(clippy::cast_possible_wrap, clippy::cast_precision_loss)]
    let biased = (bits >> 23) as i32 as f32;
    let high = m >= core::f32::consts::SQRT_2;
    let m = if high { 0.5 * m } else { m };
    let exponent = biased + if high { 1.0 } else { 0.0 } - 127.0;
    let s = (m - 1.0) / (m + 1.0);
    let z = s * s;
    let series = 1.0 + z * (1.0 / 3.0 + z * (1.0 / 5.0 + z * (1.0 / 7.0 + z * (1.0 / 9.0))));
    exponent * LN2 + 2.0 * s * series
}

/// QPSO's draws (eqs 27–28) from raw 64-bit draws, one raw draw per particle-dimension:
/// `sigma[k]`, uniform on `[0, 1)` (the top 31 bits), and `jump[k] = ±ln(1/u)`, with `u` uniform
/// on `(0, 1]` (24 further bits, so the jump's largest magnitude is `ln 2²⁴ ≈ 16.6`) and the sign a
/// fair coin (the lowest bit). The jump is an exponential variate scaled by the distance to
/// `mbest`: `f32`'s 24 bits are all of the precision its uniform has, and four lanes of `f32` make
/// the logarithm a quarter of its `f64` cost.
///
/// # Panics
/// If the slices' lengths differ.
pub fn qpso_draws(raw: &[u64], sigma: &mut [f64], jump: &mut [f64]) {
    assert!(raw.len() == sigma.len() && raw.len() == jump.len());
    // In pieces of a size that stays in the first-level cache, each pass a simple loop over
    // one kind of lane: 64-bit draws to 32-bit uniforms, then the logarithm on four `f32` lanes
    // per register, then back to `f64` with the sign.
    const PIECE: usize = 128;
    let mut uniform = [0f32; PIECE];
    let mut log = [0f32; PIECE];
    for ((raw, sigma), jump) in raw
        .chunks(PIECE)
        .zip(sigma.chunks_mut(PIECE))
        .zip(jump.chunks_mut(PIECE))
    {
        let len = raw.len();
        for (u, &r) in uniform[..len].iter_mut().zip(raw) {
            #[allow(
                clippy::cast_possible_truncation,
                clippy::cast_possible_wrap,
                clippy::cast_precision_loss
            )]
            let bits = ((((r as u32) >> 8) + 1) as i32) as f32;
            *u = bits * UNIT24;
        }
        for (l, &u) in log[..len].iter_mut().zip(&uniform[..len]) {
            *l = ln_f32(u);
        }
        for (((s, j), &r), &l) in sigma
            .iter_mut()
            .zip(jump.iter_mut())
            .zip(raw)
            .zip(&log[..len])
        {
            #[allow(clippy::cast_possible_truncation, clippy::cast_possible_wrap)]
            let top = f64::from((r >> 33) as i32);
            *s = top * UNIT31;
            // ln(1/u) ≥ 0, a zero as +0.
            let magnitude = 0.0 - f64::from(l);
            // The sign without a branch: heads (the lowest bit set) keeps it, tails flips it.
            *j = f64::from_bits(magnitude.to_bits() ^ ((!r & 1) << 63));
        }
    }
}

/// Which random numbers a swarm draws: a setting of every swarm
/// ([`SwarmSettings::generator`](super::SwarmSettings::generator)), so a configuration written
/// before the generator changed still replays bit for bit.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SwarmGenerator {
    /// [`LaneRng`], and QPSO's jumps from [`qpso_draws`] (`f32` logarithm, 24-bit `u`). The
    /// default from configuration version 3.
    #[default]
    Lanes,
    /// One xoshiro256++ stream ([`SwarmRng`]), and QPSO's jumps in `f64` from a 30-bit `u`
    /// ([`NaturalLog`]): what configuration versions 1 and 2 drew.
    Stream,
}

impl SwarmGenerator {
    /// Its name in configurations: `lanes` or `stream`.
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            SwarmGenerator::Lanes => "lanes",
            SwarmGenerator::Stream => "stream",
        }
    }
}

/// A swarm's random numbers, by its [`SwarmGenerator`].
#[derive(Clone, Debug)]
pub enum SwarmDraws {
    /// Four lanes.
    Lanes(LaneRng),
    /// One stream.
    Stream(SwarmRng),
}

impl SwarmDraws {
    /// The generator `generator` started from `seed`.
    #[must_use]
    pub fn new(generator: SwarmGenerator, seed: u64) -> Self {
        match generator {
            SwarmGenerator::Lanes => SwarmDraws::Lanes(LaneRng::from_seed(seed)),
            SwarmGenerator::Stream => SwarmDraws::Stream(SwarmRng::from_seed(seed)),
        }
    }

    /// Which generator this is.
    #[must_use]
    pub fn generator(&self) -> SwarmGenerator {
        match self {
            SwarmDraws::Lanes(_) => SwarmGenerator::Lanes,
            SwarmDraws::Stream(_) => SwarmGenerator::Stream,
        }
    }

    /// Fills `out` with the next raw draws.
    #[inline]
    pub fn fill(&mut self, out: &mut [u64]) {
        match self {
            SwarmDraws::Lanes(rng) => rng.fill(out),
            SwarmDraws::Stream(rng) => {
                for raw in out {
                    *raw = rng.next_u64();
                }
            }
        }
    }

    /// Uniform on `[lo, hi)` (53 bits).
    #[inline]
    pub fn between(&mut self, lo: f64, hi: f64) -> f64 {
        match self {
            SwarmDraws::Lanes(rng) => rng.between(lo, hi),
            SwarmDraws::Stream(rng) => rng.between(lo, hi),
        }
    }
}

/// QPSO's draws as configuration versions 1 and 2 made them ([`SwarmGenerator::Stream`]):
/// `σ` (31 bits), `u` on `(0, 1]` (30 bits) and the coin of [`SwarmRng::qpso_triple_from`],
/// the jump `±ln(1/u)` by [`NaturalLog`] in `f64`.
pub fn qpso_draws_v2(raw: &[u64], sigma: &mut [f64], jump: &mut [f64]) {
    let log = NaturalLog;
    for ((&r, s), j) in raw.iter().zip(sigma.iter_mut()).zip(jump.iter_mut()) {
        let (sig, u, plus) = SwarmRng::qpso_triple_from(r);
        let magnitude = -log.ln(u);
        *s = sig;
        *j = if plus { magnitude } else { -magnitude };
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

    #[test]
    fn the_lanes_are_xoshiro_streams_one_jump_apart_interleaved() {
        use rand_core::Rng as _;
        for seed in [0, 7, u64::MAX] {
            // The reference: rand_xoshiro's generator of the seed, jumped j times for lane j.
            let mut reference: Vec<Xoshiro256PlusPlus> = Vec::new();
            let mut lane = Xoshiro256PlusPlus::seed_from_u64(seed);
            for _ in 0..LANES {
                reference.push(lane.clone());
                lane.jump();
            }
            let mut lanes = LaneRng::from_seed(seed);
            for k in 0..4 * 64 + 3 {
                assert_eq!(
                    lanes.next_u64(),
                    reference[k % LANES].next_u64(),
                    "draw {k}"
                );
            }
        }
    }

    #[test]
    fn filling_gives_the_draws_one_by_one() {
        let mut one = LaneRng::from_seed(11);
        let mut blocks = LaneRng::from_seed(11);
        // Lengths that start and end inside a block.
        for len in [1, 3, 8, 5, 0, 100, 7] {
            let mut out = vec![0u64; len];
            blocks.fill(&mut out);
            let expected: Vec<u64> = (0..len).map(|_| one.next_u64()).collect();
            assert_eq!(out, expected, "a fill of {len}");
        }
        let mut draws = SwarmDraws::new(SwarmGenerator::Stream, 11);
        let mut stream = SwarmRng::from_seed(11);
        let mut out = [0u64; 9];
        draws.fill(&mut out);
        assert!(out.iter().all(|&d| d == stream.next_u64()));
    }

    #[test]
    fn the_f32_logarithm_is_within_3e_7_of_libm() {
        let mut worst: f64 = 0.0;
        let mut check = |k: u32| {
            #[allow(clippy::cast_precision_loss)]
            let u = k as f32 * UNIT24;
            let exact = libm::log(f64::from(u));
            let got = f64::from(ln_f32(u));
            let error = if exact == 0.0 {
                got.abs()
            } else {
                ((got - exact) / exact).abs()
            };
            worst = worst.max(error);
        };
        // Every 24-bit u near both ends, and a stride through the rest.
        for k in (1..=4096).chain((1 << 24) - 4096..=(1 << 24)) {
            check(k);
        }
        for k in (1..(1 << 24)).step_by(997) {
            check(k);
        }
        assert!(worst < 3e-7, "worst relative error {worst:e}");
        assert_eq!(ln_f32(1.0), 0.0);
    }

    #[test]
    fn qpso_draws_are_uniform_exponential_and_fair() {
        let mut rng = LaneRng::from_seed(5);
        let n = 200_000;
        let mut raw = vec![0u64; n];
        rng.fill(&mut raw);
        let (mut sigma, mut jump) = (vec![0.0; n], vec![0.0; n]);
        qpso_draws(&raw, &mut sigma, &mut jump);
        #[allow(clippy::cast_precision_loss)]
        let count = n as f64;
        let mean = |v: &[f64]| v.iter().sum::<f64>() / count;
        assert!(sigma.iter().all(|s| (0.0..1.0).contains(s)));
        assert!((mean(&sigma) - 0.5).abs() < 0.005);
        // |jump| = ln(1/u) is Exp(1): mean 1, second moment 2; at most ln 2²⁴.
        let magnitude: Vec<f64> = jump.iter().map(|j| j.abs()).collect();
        assert!((mean(&magnitude) - 1.0).abs() < 0.01);
        let second: Vec<f64> = magnitude.iter().map(|m| m * m).collect();
        assert!((mean(&second) - 2.0).abs() < 0.05);
        assert!(magnitude.iter().all(|&m| m <= 16.64));
        let positive = jump.iter().filter(|j| j.is_sign_positive()).count();
        #[allow(clippy::cast_precision_loss)]
        let fraction = positive as f64 / count;
        assert!((fraction - 0.5).abs() < 0.005);
        // The version-2 draws of the same raw numbers: the same σ and coin (its `u` takes 30
        // bits where this one takes the top 24 of them).
        let (mut sigma2, mut jump2) = (vec![0.0; n], vec![0.0; n]);
        qpso_draws_v2(&raw, &mut sigma2, &mut jump2);
        assert_eq!(sigma, sigma2);
        assert!(
            jump.iter().zip(&jump2).all(|(a, b)| *a == 0.0
                || *b == 0.0
                || a.is_sign_positive() == b.is_sign_positive())
        );
    }
}
