//! Reading and writing render fixtures in the gsplat `basic_case` safetensors layout:
//! `means [N,3]`, `scales [N,3]` (log), `quats [N,4]` (w,x,y,z), `coeffs [N,K,3]` (SH),
//! `opacities [N]` (logits), optional `out_img [H,W,4]` and `v_out_img [H,W,4]`.

use crate::gaussians::{GaussianData, sh_coeff_count};
use anyhow::{Context, Result, anyhow, bail, ensure};
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use std::collections::BTreeMap;
use std::path::Path;

/// A float tensor read from a file: row-major values and shape.
#[derive(Clone, Debug, PartialEq)]
pub struct HostTensor {
    /// Shape.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub values: Vec<f32>,
}

/// All `F32` tensors of a safetensors file, by name.
pub fn read_safetensors(path: &Path) -> Result<BTreeMap<String, HostTensor>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let file = SafeTensors::deserialize(&bytes)
        .map_err(|e| anyhow!("{}: not a valid safetensors file: {e}", path.display()))?;
    let mut out = BTreeMap::new();
    for (name, view) in file.tensors() {
        if view.dtype() != Dtype::F32 {
            bail!(
                "{}: tensor `{name}` has dtype {:?}, expected F32",
                path.display(),
                view.dtype()
            );
        }
        let values = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        out.insert(
            name,
            HostTensor {
                shape: view.shape().to_vec(),
                values,
            },
        );
    }
    Ok(out)
}

/// Writes `F32` tensors to a safetensors file atomically.
pub fn write_safetensors(path: &Path, tensors: &BTreeMap<String, HostTensor>) -> Result<()> {
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = tensors
        .iter()
        .map(|(k, t)| {
            (
                k.clone(),
                t.values.iter().flat_map(|v| v.to_le_bytes()).collect(),
                t.shape.clone(),
            )
        })
        .collect();
    let views = bytes
        .iter()
        .map(|(k, b, s)| Ok((k.clone(), TensorView::new(Dtype::F32, s.clone(), b)?)))
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()
        .map_err(|e| anyhow!("building safetensors views: {e}"))?;
    let data = safetensors::serialize(views, None).map_err(|e| anyhow!("serialising: {e}"))?;
    crate::image_io::write_atomic(path, &data)
}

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
