//! Density control on the device against its host reference: the row order behind it, and the
//! same decisions, rows and moments from both paths.

use super::{device, host, params_with_moments};
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use prisplat::row_order::{count_set, order_descending, set_rows_first};
use prisplat::train::config::DensifyConfig;
use prisplat::train::density::{DensifyStep, DensityStats};
use prisplat::train::density_device::densify_and_prune_on_device;
use prisplat::train::density_host::densify_and_prune_on_host;
use prisplat::train::params::GaussianParams;

fn ids(t: Tensor<1, Int>) -> Vec<i64> {
    t.into_data().iter::<i64>().collect()
}

/// Deterministic pseudo-random values in [0, 1) (a 64-bit LCG), so the test needs no RNG.
fn uniform(n: usize, seed: u64) -> Vec<f32> {
    crate::common::lcg_states(n, seed)
        .map(|state| (state >> 40) as f32 / (1u64 << 24) as f32)
        .collect()
}

#[test]
fn the_device_order_is_a_stable_descending_sort_with_nan_last() {
    let device = device();
    // 5 000 rows: several radix blocks; few distinct values, so ties abound; negatives, ±0, ±∞.
    let n = 5000;
    let mut values: Vec<f32> = uniform(n, 3)
        .into_iter()
        .map(|u| ((u * 40.0).floor() - 20.0) / 4.0)
        .collect();
    values[7] = f32::NAN;
    values[8] = f32::INFINITY;
    values[9] = f32::NEG_INFINITY;
    values[10] = -0.0;
    values[4999] = f32::NAN;
    let mut want: Vec<usize> = (0..n).collect();
    let key = |v: f32| if v.is_nan() { f32::NEG_INFINITY } else { v };
    // Rust's sort_by is stable: equal keys keep ascending row order. −0 and +0 compare equal
    // here but the device orders +0 first; neither sits at row 10's value twice.
    want.sort_by(|&a, &b| key(values[b]).total_cmp(&key(values[a])));
    let got = ids(order_descending(Tensor::<1>::from_data(
        TensorData::new(values.clone(), [n]),
        &device,
    )));
    let got_values: Vec<f32> = got.iter().map(|&i| key(values[i as usize])).collect();
    let want_values: Vec<f32> = want.iter().map(|&i| key(values[i])).collect();
    assert_eq!(got_values, want_values, "the order sorts by value");
    for w in got.windows(2) {
        let (a, b) = (w[0] as usize, w[1] as usize);
        if key(values[a]) == key(values[b]) && values[a].to_bits() == values[b].to_bits() {
            assert!(a < b, "ties keep their row order: {a} before {b}");
        }
    }
    assert_eq!(
        &got[n - 3..],
        &[7, 9, 4999],
        "NaN ranks last, as −∞ (row 9), in row order"
    );

    let flags: Vec<bool> = uniform(n, 5).into_iter().map(|u| u < 0.3).collect();
    let set: Vec<i64> = (0..n as i64).filter(|&i| flags[i as usize]).collect();
    let rest: Vec<i64> = (0..n as i64).filter(|&i| !flags[i as usize]).collect();
    let got = ids(set_rows_first(Tensor::<1, Bool>::from_data(
        TensorData::new(flags, [n]),
        &device,
    )));
    assert_eq!(&got[..set.len()], set.as_slice());
    assert_eq!(&got[set.len()..], rest.as_slice());

    // Counts past the lengths where burn's reduce was seen to drop partial sums.
    for (n, seed) in [(262_144, 1), (1_000_003, 2)] {
        let flags: Vec<bool> = uniform(n, seed).into_iter().map(|u| u < 0.3).collect();
        let want = flags.iter().filter(|&&f| f).count() as i64;
        let flags = Tensor::<1, Bool>::from_data(TensorData::new(flags, [n]), &device);
        for _ in 0..3 {
            assert_eq!(ids(count_set(flags.clone())), vec![want], "{n} flags");
        }
    }
}

/// A random set of `n` Gaussians with statistics that make about a quarter candidates (small
/// and large), a tenth faint, a tenth large on screen, and a few non-finite gradients.
fn scene(n: usize, device: &Device) -> (GaussianParams, DensityStats) {
    let mut data = prisplat::synthetic::random_gaussians(n, 1, 11);
    let u = uniform(4 * n, 17);
    for i in 0..n {
        let s = -7.0 + 6.0 * u[i];
        data.log_scales[3 * i..3 * i + 3].copy_from_slice(&[s, s - 0.3, s - 0.6]);
        data.opacity_logits[i] = if u[n + i] < 0.1 {
            -7.0
        } else {
            4.0 * u[n + i] - 1.0
        };
    }
    let params = params_with_moments(&data, device);
    let grad: Vec<f32> = (0..n)
        .map(|i| match i % 97 {
            0 => f32::NAN,
            1 => f32::INFINITY,
            _ => 1e-3 * u[2 * n + i],
        })
        .collect();
    let visible: Vec<f32> = (0..n).map(|i| (i % 4) as f32).collect();
    let radius: Vec<f32> = (0..n).map(|i| 40.0 * u[3 * n + i] * u[3 * n + i]).collect();
    let f = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [n]), device);
    let stats = DensityStats {
        grad_sum: f(grad.iter().zip(&visible).map(|(g, c)| g * c).collect()),
        visible_count: f(visible),
        max_radius: f(radius),
    };
    (params, stats)
}

fn moment_1(p: &GaussianParams) -> Vec<f32> {
    host(p.means.state.clone().unwrap().momentum.moment_1)
}

#[test]
fn densification_on_the_device_decides_as_the_host_does() {
    let device = device();
    let n = 3000;
    let config = DensifyConfig {
        grad_threshold: 2e-4,
        ..Default::default()
    };
    assert!(config.prune_large);
    // Without a budget cut, with one (strongest first), with the large prune off (before the
    // first reset), and a set the prune would empty (most opaque kept).
    let cases = [
        (n * 2, 1000, false),
        (n + 150, 1000, false),
        (n * 2, 100, false),
        (n * 2, 1000, true),
    ];
    for (max_gaussians, iteration, all_faint) in cases {
        let (mut on_host, stats) = scene(n, &device);
        if all_faint {
            on_host.opacity_logits.value =
                on_host.opacity_logits.value.clone().mul_scalar(0.0) - 9.0;
        }
        let mut on_device = on_host.clone();
        let step = DensifyStep {
            config: &config,
            extent: 3.0,
            iteration,
            max_gaussians,
            seed: 5,
        };
        let want = densify_and_prune_on_host(&mut on_host, &stats, &step);
        let got = densify_and_prune_on_device(&mut on_device, &stats, &step);
        eprintln!("budget {max_gaussians}, iteration {iteration}: {want:?}");
        assert_eq!(got, want);
        assert!(want.cloned > 50 && want.split > 50, "{want:?}");
        assert!(want.pruned > 50, "{want:?}");
        if max_gaussians < 2 * n {
            assert!(want.over_budget > 0, "{want:?}");
        }
        let (h, d) = (on_host.to_data(), on_device.to_data());
        // Survivors and clones first, the children last: all but the children's positions
        // are the same values in the same rows.
        assert_eq!(d.log_scales, h.log_scales);
        assert_eq!(d.quats, h.quats);
        assert_eq!(d.sh_coeffs, h.sh_coeffs);
        assert_eq!(d.opacity_logits, h.opacity_logits);
        assert_eq!(moment_1(&on_device), moment_1(&on_host));
        // Only the children's positions may differ (rounding), and they are the last rows.
        let first_moved = (0..h.len())
            .find(|&r| d.means[3 * r..3 * r + 3] != h.means[3 * r..3 * r + 3])
            .unwrap_or(h.len());
        let children = h.len() - first_moved;
        assert!(children <= 2 * want.split, "{children} rows moved");
        if !all_faint {
            assert!(children > 50, "the children survive: {children}");
        }
        // The device path draws the host's normals in the host's order (one seeded generator,
        // not the device's process-wide one): each child lies where the host's does, up to the
        // rounding of the two rotation formulas.
        for r in first_moved..h.len() {
            let gap: f32 = (0..3)
                .map(|k| (d.means[3 * r + k] - h.means[3 * r + k]).powi(2))
                .sum::<f32>()
                .sqrt();
            let size: f32 = (0..3).map(|k| h.means[3 * r + k].abs()).sum();
            assert!(gap < 1e-5 * (1.0 + size), "child row {r}: {gap} apart");
        }
    }
}
