//! Seeded randomness: one master seed, named ChaCha streams.
//!
//! Every value that feeds the simulation is drawn here with portable integer and bit
//! operations and `libm` transcendentals, so native and wasm32 draw the same numbers.

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The named random streams of one run. Each is derived from the master seed and its name,
/// so adding a stream never shifts the numbers of another.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stream {
    /// Initial object poses and goals, drawn by `Env::reset`.
    Env,
    /// Per-episode seeds of demo collection.
    Demos,
    /// Random actions (benchmarks, warm-up).
    Actions,
    /// Exploration noise.
    Noise,
    /// Replay sampling and slot replacement.
    Replay,
    /// Network initialisation.
    Init,
    /// Evaluation episode seeds.
    Eval,
    /// HER samples that feed the normalisers.
    Norm,
    /// The inverse-dynamics model of `replay.demos = "inferred"`: its initial weights, then
    /// its minibatches.
    Idm,
}

impl Stream {
    // The tags spell the stream names in ASCII, so the digits group by byte, not by four.
    #[allow(clippy::unusual_byte_groupings)]
    fn tag(self) -> u64 {
        match self {
            Stream::Env => 0x656e_76,
            Stream::Demos => 0x6465_6d6f,
            Stream::Actions => 0x6163_74,
            Stream::Noise => 0x6e6f_6973,
            Stream::Replay => 0x7265_706c,
            Stream::Init => 0x696e_6974,
            Stream::Eval => 0x6576_616c,
            Stream::Norm => 0x6e6f_726d,
            Stream::Idm => 0x6964_6d,
        }
    }
}

/// A ChaCha8 stream for `seed` and `stream`.
pub fn stream(seed: u64, stream: Stream) -> Rng32 {
    Rng32(ChaCha8Rng::seed_from_u64(splitmix64(seed ^ splitmix64(stream.tag()))))
}

/// SplitMix64 finaliser: spreads nearby seeds (0, 1, 2, ...) over the whole key space.
pub fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// A seeded generator with the few portable draws the scenes need.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Rng32(ChaCha8Rng);

impl Rng32 {
    /// A generator seeded directly (used for per-episode resets).
    pub fn from_seed(seed: u64) -> Self {
        Rng32(ChaCha8Rng::seed_from_u64(splitmix64(seed)))
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f32 {
        self.0.random::<f32>()
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }

    /// Standard normal by Box-Muller with `libm`, identical on every target.
    pub fn normal(&mut self) -> f32 {
        // 1 - u keeps the logarithm's argument in (0, 1].
        let u1 = 1.0 - self.0.random::<f64>();
        let u2 = self.0.random::<f64>();
        (libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(2.0 * core::f64::consts::PI * u2)) as f32
    }

    /// Uniform integer in 0..n (n > 0), with a u32 draw so that usize width does not matter.
    pub fn below(&mut self, n: u32) -> u32 {
        self.0.random_range(0..n)
    }

    /// Fisher-Yates shuffle drawing u32 indices (portable across pointer widths).
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i as u32 + 1) as usize;
            items.swap(i, j);
        }
    }

    /// A fresh 64-bit value (episode seeds).
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_differ_and_repeat() {
        let a: Vec<u64> = (0..4).map(|_| stream(1, Stream::Env).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]), "same seed, same stream, same numbers");
        assert_ne!(stream(1, Stream::Env).next_u64(), stream(1, Stream::Demos).next_u64());
        assert_ne!(stream(1, Stream::Env).next_u64(), stream(2, Stream::Env).next_u64());
    }

    #[test]
    fn normal_has_unit_moments() {
        let mut r = Rng32::from_seed(3);
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal() as f64).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
    }

    #[test]
    fn shuffle_is_a_permutation() {
        let mut r = Rng32::from_seed(9);
        let mut v: Vec<u32> = (0..12).collect();
        r.shuffle(&mut v);
        let mut sorted = v.clone();
        sorted.sort();
        assert_eq!(sorted, (0..12).collect::<Vec<_>>());
        assert_ne!(v, (0..12).collect::<Vec<_>>());
    }
}
