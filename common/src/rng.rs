//! The one random number generator of etmapg: xoshiro256++ (Blackman and Vigna), seeded through
//! SplitMix64. Every random draw in the project (initial states, perturbations, action and trigger
//! sampling, weight initialisation, minibatch shuffles) comes from an `Rng` derived from the run's
//! configured seed, so that the same seed reproduces the same run.
//!
//! Independent streams (one per environment instance, one per component) come from
//! [`Rng::stream`], which hashes the stream index into the seed.

/// xoshiro256++: 256 bits of state, period 2^256 - 1, fast and statistically strong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rng {
    state: [u64; 4],
}

/// SplitMix64's output function: a bijective 64-bit mixer.
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

impl Rng {
    /// A generator whose 256-bit state is filled by SplitMix64 started at `seed`, the seeding the
    /// xoshiro authors recommend.
    pub fn new(seed: u64) -> Self {
        let mut sm = seed;
        let mut next = || {
            sm = sm.wrapping_add(GOLDEN_GAMMA);
            mix64(sm)
        };
        Self {
            state: [next(), next(), next(), next()],
        }
    }

    /// Generator number `index` of the family derived from `seed`: streams of one seed are
    /// unrelated to each other and to `Rng::new(seed)`.
    pub fn stream(seed: u64, index: u64) -> Self {
        Self::new(mix64(seed) ^ mix64(index.wrapping_add(1).wrapping_mul(GOLDEN_GAMMA)))
    }

    /// A generator built from a raw state (for checkpoints and tests). An all-zero state is a
    /// fixed point of xoshiro and is replaced by the state of `Rng::new(0)`.
    pub fn from_state(state: [u64; 4]) -> Self {
        if state == [0; 4] {
            Self::new(0)
        } else {
            Self { state }
        }
    }

    /// The raw state, to store in a checkpoint and restore with [`Rng::from_state`].
    pub fn state(&self) -> [u64; 4] {
        self.state
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.state;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1) with 53 random bits.
    #[inline]
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [0, 1) with 24 random bits.
    #[inline]
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u32 << 24) as f32)
    }

    /// Uniform in [low, high), computed as `low + (high - low) * U` like numpy's `uniform`.
    #[inline]
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.next_f64()
    }

    /// Uniform integer in `0..n` (`n > 0`), by Lemire's multiply-and-reject method (unbiased).
    #[inline]
    pub fn below(&mut self, n: u32) -> u32 {
        debug_assert!(n > 0, "below(0) has no values to draw from");
        let n64 = u64::from(n);
        let mut m = u64::from(self.next_u64() as u32) * n64;
        if (m as u32) < n {
            let threshold = n.wrapping_neg() % n;
            while (m as u32) < threshold {
                m = u64::from(self.next_u64() as u32) * n64;
            }
        }
        (m >> 32) as u32
    }

    /// A standard normal draw, by the Box-Muller transform of two uniform draws (the cosine
    /// half; the sine half is not kept, so every draw takes two `next_u64`).
    #[inline]
    pub fn normal(&mut self) -> f64 {
        // 1 - U is in (0, 1], so its logarithm is finite.
        let radius = (-2.0 * (1.0 - self.next_f64()).ln()).sqrt();
        radius * (std::f64::consts::TAU * self.next_f64()).cos()
    }

    /// A Fisher-Yates shuffle of `items`.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i as u32 + 1) as usize;
            items.swap(i, j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_core::{Rng as _, SeedableRng};
    use rand_xoshiro::Xoshiro256PlusPlus;

    #[test]
    fn matches_the_reference_xoshiro256plusplus() {
        // rand_xoshiro is an independent implementation of the same generator; from_seed takes the
        // state as little-endian bytes.
        let state = [1u64, 2, 3, 4];
        let mut bytes = [0u8; 32];
        for (chunk, word) in bytes.chunks_mut(8).zip(state) {
            chunk.copy_from_slice(&word.to_le_bytes());
        }
        let mut reference = Xoshiro256PlusPlus::from_seed(bytes);
        let mut ours = Rng::from_state(state);
        // The first output by hand: rotl(s0 + s3, 23) + s0 = rotl(5, 23) + 1 = 5 * 2^23 + 1.
        assert_eq!(ours.clone().next_u64(), 41_943_041);
        for _ in 0..1000 {
            assert_eq!(ours.next_u64(), reference.next_u64());
        }
    }

    #[test]
    fn splitmix_seeding_matches_its_definition() {
        // SplitMix64 started at 0 yields 0xE220A8397B1DCDAF first (Vigna's reference splitmix64.c).
        let rng = Rng::new(0);
        assert_eq!(rng.state()[0], 0xE220_A839_7B1D_CDAF);
    }

    #[test]
    fn streams_differ_and_repeat() {
        let a: Vec<u64> = (0..4).map(|_| Rng::stream(7, 0).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        let firsts: Vec<u64> = (0..64).map(|i| Rng::stream(7, i).next_u64()).collect();
        let mut unique = firsts.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), firsts.len());
        assert_ne!(Rng::stream(7, 0).next_u64(), Rng::new(7).next_u64());
    }

    #[test]
    fn below_is_uniform() {
        // 60_000 draws over 6 values: each count is Binomial(60000, 1/6), sd ~91; 6 sd bounds.
        let mut rng = Rng::new(3);
        let mut counts = [0u32; 6];
        for _ in 0..60_000 {
            counts[rng.below(6) as usize] += 1;
        }
        for c in counts {
            assert!((c as i64 - 10_000).abs() < 550, "{counts:?}");
        }
    }

    #[test]
    fn unit_floats_stay_in_range_with_the_right_mean() {
        let mut rng = Rng::new(11);
        let n = 100_000;
        let mut sum = 0.0;
        for _ in 0..n {
            let x = rng.next_f64();
            assert!((0.0..1.0).contains(&x));
            let y = rng.next_f32();
            assert!((0.0..1.0).contains(&y));
            sum += x;
        }
        // Mean of U(0,1) is 0.5 with sd 1/sqrt(12 n) ~ 0.0009.
        assert!((sum / n as f64 - 0.5).abs() < 0.005);
    }
}
