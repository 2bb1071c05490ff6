//! The crate's one normal sampler (rand 0.9 has none without `rand_distr`): Box–Muller on two
//! uniforms, for the density control's split offsets and the benchmark generator's point
//! jitter. Deterministic for a seeded generator.

use rand::Rng;

/// One N(0, 1) sample from `rng` (Box–Muller; the first uniform is kept above `f32::EPSILON`
/// so its logarithm is finite).
pub fn standard_normal(rng: &mut impl Rng) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn samples_have_the_moments_of_a_standard_normal() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let n = 200_000;
        let samples: Vec<f64> = (0..n).map(|_| standard_normal(&mut rng) as f64).collect();
        let mean = samples.iter().sum::<f64>() / n as f64;
        let var = samples.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "variance {var}");
        assert!(samples.iter().all(|x| x.is_finite()));
    }
}
