//! Seed derivation shared by both sides: SplitMix64's output function, which the actors chain
//! over (run seed, actor id, incarnation) and the evaluation over (run seed, epoch, episode), so
//! that no two streams of a run share a seed.

/// SplitMix64's output function: a bijective mix of the 64 bits of `z`.
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::splitmix64;

    /// The reference values of SplitMix64 seeded 0 (Vigna's `splitmix64.c`: the state advances by
    /// the golden gamma before each output), so seeds stay what they were in every run folder.
    #[test]
    fn matches_the_reference_sequence() {
        let gamma = 0x9E37_79B9_7F4A_7C15u64;
        let outputs: Vec<u64> = (0..3u64).map(|i| splitmix64(i.wrapping_mul(gamma))).collect();
        assert_eq!(outputs, [0xE220_A839_7B1D_CDAF, 0x6E78_9E6A_A1B9_65F4, 0x06C4_5D18_8009_454F]);
    }
}
