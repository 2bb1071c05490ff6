//! Reading and writing render fixtures in the gsplat `basic_case` safetensors layout:
//! `means [N,3]`, `scales [N,3]` (log), `quats [N,4]` (w,x,y,z), `coeffs [N,K,3]` (SH),
//! `opacities [N]` (logits), optional `out_img [H,W,4]` and `v_out_img [H,W,4]`.

use crate::gaussians::{GaussianData, sh_coeff_count};
pub use crate::weights::{HostTensor, read_safetensors, write_safetensors};
use anyhow::{Result, anyhow, bail, ensure};
use std::collections::BTreeMap;
use std::path::Path;

fn take(
    tensors: &BTreeMap<String, HostTensor>,
    path: &Path,
    name: &str,
    expected: &[Option<usize>],
) -> Result<HostTensor> {
    let t = tensors
        .get(name)
        .ok_or_else(|| anyhow!("{}: missing tensor `{name}`", path.display()))?;
    let ok = t.shape.len() == expected.len()
        && t.shape
            .iter()
            .zip(expected)
            .all(|(a, e)| e.is_none_or(|e| e == *a));
    if !ok {
        let want: Vec<String> = expected
            .iter()
            .map(|e| e.map_or("_".to_string(), |v| v.to_string()))
            .collect();
        bail!(
            "{}: tensor `{name}` has shape {:?}, expected [{}]",
            path.display(),
            t.shape,
            want.join(", ")
        );
    }
    Ok(t.clone())
}

/// Gaussians of a `basic_case`-layout file (shapes checked, values not).
pub fn gaussians_from_tensors(
    tensors: &BTreeMap<String, HostTensor>,
    path: &Path,
) -> Result<GaussianData> {
    let means = take(tensors, path, "means", &[None, Some(3)])?;
    let n = means.shape[0];
    let scales = take(tensors, path, "scales", &[Some(n), Some(3)])?;
    let quats = take(tensors, path, "quats", &[Some(n), Some(4)])?;
    let coeffs = take(tensors, path, "coeffs", &[Some(n), None, Some(3)])?;
    let opacities = take(tensors, path, "opacities", &[Some(n)])?;
    let k = coeffs.shape[1];
    let degree = (0..=3u32)
        .find(|d| sh_coeff_count(*d) == k)
        .ok_or_else(|| {
            anyhow!(
                "{}: `coeffs` has {k} SH coefficients; expected 1, 4, 9 or 16",
                path.display()
            )
        })?;
    ensure!(
        n > 0 || means.values.is_empty(),
        "{}: inconsistent `means`",
        path.display()
    );
    Ok(GaussianData {
        means: means.values,
        log_scales: scales.values,
        quats: quats.values,
        sh_coeffs: coeffs.values,
        opacity_logits: opacities.values,
        sh_degree: degree,
    })
}

/// The optional upstream gradient `v_out_img [H,W,4]` of a fixture, shape-checked.
pub fn upstream_gradient(
    tensors: &BTreeMap<String, HostTensor>,
    path: &Path,
    height: usize,
    width: usize,
) -> Result<Option<HostTensor>> {
    if !tensors.contains_key("v_out_img") {
        return Ok(None);
    }
    take(
        tensors,
        path,
        "v_out_img",
        &[Some(height), Some(width), Some(4)],
    )
    .map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tensor(shape: &[usize]) -> HostTensor {
        HostTensor {
            shape: shape.to_vec(),
            values: vec![0.5; shape.iter().product()],
        }
    }

    fn case(n: usize) -> BTreeMap<String, HostTensor> {
        BTreeMap::from([
            ("means".to_string(), tensor(&[n, 3])),
            ("scales".to_string(), tensor(&[n, 3])),
            ("quats".to_string(), tensor(&[n, 4])),
            ("coeffs".to_string(), tensor(&[n, 4, 3])),
            ("opacities".to_string(), tensor(&[n])),
        ])
    }

    #[test]
    fn round_trip_and_clear_errors() {
        let dir = std::env::temp_dir().join(format!("prisplat-fixture-{}", std::process::id()));
        let path = dir.join("case.safetensors");
        write_safetensors(&path, &case(5)).unwrap();
        let back = read_safetensors(&path).unwrap();
        let data = gaussians_from_tensors(&back, &path).unwrap();
        assert_eq!((data.len(), data.sh_degree), (5, 1));

        let mut missing = case(5);
        missing.remove("quats");
        let err = gaussians_from_tensors(&missing, &path)
            .unwrap_err()
            .to_string();
        assert!(err.contains("missing tensor `quats`"), "{err}");

        let mut wrong = case(5);
        wrong.insert("opacities".into(), tensor(&[4]));
        let err = gaussians_from_tensors(&wrong, &path)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`opacities` has shape [4], expected [5]"),
            "{err}"
        );

        let mut bad_sh = case(5);
        bad_sh.insert("coeffs".into(), tensor(&[5, 5, 3]));
        assert!(
            gaussians_from_tensors(&bad_sh, &path)
                .unwrap_err()
                .to_string()
                .contains("5 SH coefficients")
        );

        let mut grad = case(5);
        grad.insert("v_out_img".into(), tensor(&[2, 3, 4]));
        assert!(upstream_gradient(&grad, &path, 2, 3).unwrap().is_some());
        assert!(
            upstream_gradient(&grad, &path, 3, 3)
                .unwrap_err()
                .to_string()
                .contains("v_out_img")
        );

        std::fs::write(&path, b"not a safetensors file").unwrap();
        assert!(
            read_safetensors(&path)
                .unwrap_err()
                .to_string()
                .contains("not a valid safetensors")
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
