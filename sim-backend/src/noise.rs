//! Seeded random processes.
//!
//! Every random number in the simulated rig comes from a [`NoiseStream`]: xoshiro256++ seeded
//! through SplitMix64, with Gaussian samples by the Marsaglia polar method. Each simulator and
//! each sensor gets its own stream derived from the scenario seed ([`NoiseStream::for_stream`]),
//! so a run is bit-for-bit repeatable and adding a sensor or a simulator never shifts the
//! numbers another sensor sees.

/// Which random process a stream feeds. The tag of each kind is fixed forever: changing it
/// would change every recorded run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StreamKind {
    /// The gyro: turn-on bias, angle random walk, bias walk.
    Gyro,
    /// The camera position fixes: position and heading noise, dropouts.
    CameraFix,
    /// The tether reel's sensors.
    Reel,
    /// The overhead camera renderer.
    CameraRender,
    /// Any other process; pick a tag not used elsewhere.
    Other(u32),
}

impl StreamKind {
    /// The stable number that seeds this kind of stream.
    pub fn tag(self) -> u64 {
        match self {
            StreamKind::Gyro => 1,
            StreamKind::CameraFix => 2,
            StreamKind::Reel => 3,
            StreamKind::CameraRender => 4,
            StreamKind::Other(n) => 0x1_0000_0000 | u64::from(n),
        }
    }
}

/// SplitMix64 expands one seed into well-mixed state words (the shared generator).
pub use rig_api::planar::SplitMix64;

/// One independent stream of uniform and Gaussian random numbers (xoshiro256++).
#[derive(Clone, Debug)]
pub struct NoiseStream {
    s: [u64; 4],
    /// The second value of the last polar-method pair, used on the next call.
    spare_gaussian: Option<f64>,
}

impl NoiseStream {
    /// A stream seeded directly from `seed` (expanded with SplitMix64, so any seed, zero
    /// included, gives a valid non-zero state).
    pub fn from_seed(seed: u64) -> Self {
        let mut sm = SplitMix64::new(seed);
        let s = [sm.next_u64(), sm.next_u64(), sm.next_u64(), sm.next_u64()];
        NoiseStream {
            s,
            spare_gaussian: None,
        }
    }

    /// The stream of one process of one simulator, derived from the scenario seed.
    ///
    /// The (simulator, kind) pair is hashed into the seed, so streams do not depend on how many
    /// other streams exist or in which order they were made.
    pub fn for_stream(scenario_seed: u64, simulator: u8, kind: StreamKind) -> Self {
        let base = SplitMix64::new(scenario_seed).next_u64();
        let key = (u64::from(simulator) << 40) ^ kind.tag();
        let mixed = SplitMix64::new(base ^ SplitMix64::new(key).next_u64()).next_u64();
        NoiseStream::from_seed(mixed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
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

    /// A uniform number in [0, 1), with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// True with probability `p` (clamped to [0, 1]). Always draws exactly one number, so the
    /// stream advances the same way whatever `p` is.
    pub fn bernoulli(&mut self, p: f64) -> bool {
        self.uniform() < p
    }

    /// A standard normal sample (mean 0, standard deviation 1).
    pub fn standard_normal(&mut self) -> f64 {
        if let Some(z) = self.spare_gaussian.take() {
            return z;
        }
        loop {
            let u = 2.0 * self.uniform() - 1.0;
            let v = 2.0 * self.uniform() - 1.0;
            let s = u * u + v * v;
            if s > 0.0 && s < 1.0 {
                let factor = (-2.0 * s.ln() / s).sqrt();
                self.spare_gaussian = Some(v * factor);
                return u * factor;
            }
        }
    }

    /// A normal sample with standard deviation `sigma` (zero sigma gives exactly zero but
    /// still advances the stream, so enabling one noise term does not shift the others).
    pub fn normal(&mut self, sigma: f64) -> f64 {
        sigma * self.standard_normal()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xoshiro256plusplus_matches_reference_values() {
        // The reference implementation's outputs from state {1, 2, 3, 4}.
        let mut rng = NoiseStream {
            s: [1, 2, 3, 4],
            spare_gaussian: None,
        };
        assert_eq!(rng.next_u64(), 41_943_041);
        assert_eq!(rng.next_u64(), 58_720_359);
        assert_eq!(rng.next_u64(), 3_588_806_011_781_223);
    }

    #[test]
    fn streams_differ_by_simulator_and_kind_and_repeat_by_seed() {
        let first = |sim, kind| NoiseStream::for_stream(7, sim, kind).next_u64();
        assert_eq!(first(1, StreamKind::Gyro), first(1, StreamKind::Gyro));
        assert_ne!(first(1, StreamKind::Gyro), first(2, StreamKind::Gyro));
        assert_ne!(first(1, StreamKind::Gyro), first(1, StreamKind::CameraFix));
        assert_ne!(
            NoiseStream::for_stream(7, 1, StreamKind::Gyro).next_u64(),
            NoiseStream::for_stream(8, 1, StreamKind::Gyro).next_u64()
        );
    }

    #[test]
    fn uniform_and_normal_moments() {
        let mut rng = NoiseStream::from_seed(42);
        let n = 200_000;
        let (mut sum_u, mut sum_z, mut sum_z2) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let u = rng.uniform();
            assert!((0.0..1.0).contains(&u));
            sum_u += u;
            let z = rng.standard_normal();
            sum_z += z;
            sum_z2 += z * z;
        }
        let nf = n as f64;
        assert!((sum_u / nf - 0.5).abs() < 0.005);
        assert!((sum_z / nf).abs() < 0.01);
        assert!((sum_z2 / nf - 1.0).abs() < 0.01);
    }
}
