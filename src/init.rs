//! Initialising Gaussians from a point cloud (3DGS recipe, docs/method.md §2).

use crate::gaussians::{GaussianData, sh_coeff_count};
use crate::render::sh::SH_C0;
use kiddo::{KdTree, SquaredEuclidean};

/// Initial opacity of point-initialised Gaussians (Inria 0.1).
pub const INIT_OPACITY: f32 = 0.1;
/// Floor of the mean squared neighbour distance (Inria `clamp_min(1e-7)`).
const MIN_MEAN_SQ_DISTANCE: f32 = 1e-7;
/// Neighbours averaged for the initial scale (Inria: 3 nearest).
const NEIGHBOURS: usize = 3;

/// Gaussians at `points [N][3]` with colours `rgb [N][3]` in [0,1]: SH DC from the colour,
/// isotropic scale `sqrt(mean squared distance to the 3 nearest neighbours)`, identity
/// rotation, opacity 0.1, higher SH bands zero (`sh_degree` sets how many are stored).
pub fn gaussians_from_points(
    points: &[[f32; 3]],
    rgb: &[[f32; 3]],
    sh_degree: u32,
) -> GaussianData {
    assert_eq!(points.len(), rgb.len(), "one colour per point");
    let n = points.len();
    let k = sh_coeff_count(sh_degree);
    let mut tree: KdTree<f32, 3> = KdTree::with_capacity(n.max(1));
    for (i, p) in points.iter().enumerate() {
        tree.add(p, i as u64);
    }
    let logit = (INIT_OPACITY / (1.0 - INIT_OPACITY)).ln();
    let mut data = GaussianData {
        opacity_logits: vec![logit; n],
        ..GaussianData::with_capacity(n, sh_degree)
    };
    for (p, c) in points.iter().zip(rgb) {
        let neighbours = tree.nearest_n::<SquaredEuclidean>(p, NEIGHBOURS + 1);
        let others: Vec<f32> = neighbours.iter().map(|nb| nb.distance).skip(1).collect();
        let mean_sq = if others.is_empty() {
            1.0
        } else {
            others.iter().sum::<f32>() / others.len() as f32
        };
        let log_scale = 0.5 * mean_sq.max(MIN_MEAN_SQ_DISTANCE).ln();
        data.means.extend(p);
        data.log_scales.extend([log_scale; 3]);
        data.quats.extend([1.0, 0.0, 0.0, 0.0]);
        data.sh_coeffs.extend(c.map(|v| (v - 0.5) / SH_C0 as f32));
        data.sh_coeffs.extend(std::iter::repeat_n(0.0, (k - 1) * 3));
    }
    data
}
