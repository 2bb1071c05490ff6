//! Learning-rate schedules and the deterministic view order.

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;

/// Log-linear interpolation from `start` to `end` over `total` steps (Inria
/// `get_expon_lr_func` with no delay): `exp((1−t)·ln start + t·ln end)`, t = step/total ∈ [0,1].
pub fn log_linear(start: f64, end: f64, step: usize, total: usize) -> f64 {
    if start <= 0.0 || end <= 0.0 {
        return 0.0;
    }
    let t = (step as f64 / total.max(1) as f64).clamp(0.0, 1.0);
    ((1.0 - t) * start.ln() + t * end.ln()).exp()
}

/// Linear interpolation from `start` to `end` over `total` steps.
pub fn linear(start: f64, end: f64, step: usize, total: usize) -> f64 {
    let t = (step as f64 / total.max(1) as f64).clamp(0.0, 1.0);
    start + (end - start) * t
}

/// The training view of 1-based iteration `iteration` among `num_views`: views are visited in a
/// fresh random permutation per pass (sampling without replacement, as the reference code's
/// shuffled stack; refill and pop happen in the same iteration, docs/method.md D16). A pure function
/// of (seed, iteration), so a resumed run visits the same views.
pub fn view_for_iteration(seed: u64, iteration: usize, num_views: usize) -> usize {
    let index = iteration.saturating_sub(1);
    let pass = index / num_views;
    let mut order: Vec<usize> = (0..num_views).collect();
    let mut rng = StdRng::seed_from_u64(seed ^ (pass as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    order.shuffle(&mut rng);
    order[index % num_views]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_linear_hits_both_ends() {
        assert!((log_linear(1.6e-4, 1.6e-6, 0, 100) - 1.6e-4).abs() < 1e-12);
        assert!((log_linear(1.6e-4, 1.6e-6, 100, 100) - 1.6e-6).abs() < 1e-12);
        assert!((log_linear(1.6e-4, 1.6e-6, 50, 100) - 1.6e-5).abs() < 1e-10);
    }

    #[test]
    fn every_view_once_per_pass() {
        let pass = |seed: u64, first: usize| -> Vec<usize> {
            (first..first + 7)
                .map(|it| view_for_iteration(seed, it, 7))
                .collect()
        };
        let sorted = |mut v: Vec<usize>| {
            v.sort();
            v
        };
        assert_eq!(sorted(pass(3, 1)), (0..7).collect::<Vec<_>>());
        assert_eq!(
            sorted(pass(3, 8)),
            (0..7).collect::<Vec<_>>(),
            "second pass"
        );
        // The order is shuffled (not 0..7), differs between passes and between seeds.
        assert_ne!(pass(3, 1), (0..7).collect::<Vec<_>>());
        assert_ne!(pass(3, 1), pass(3, 8));
        assert_ne!(pass(3, 1), pass(4, 1));
    }
}
