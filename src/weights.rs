//! Host f32 tensors in safetensors files: how the LPIPS and MobileNetV2 weights are read, and
//! the container of the gsplat render fixtures ([`crate::fixture`]).

use anyhow::{Context, Result, anyhow, bail};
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
    parse_safetensors(&bytes, path)
}

/// [`read_safetensors`] of bytes already read from `path` (named in errors).
pub fn parse_safetensors(bytes: &[u8], path: &Path) -> Result<BTreeMap<String, HostTensor>> {
    let file = SafeTensors::deserialize(bytes)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncated_and_random_bytes_are_errors_never_panics() {
        let tensors = BTreeMap::from([(
            "w".to_string(),
            HostTensor {
                shape: vec![2, 3],
                values: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            },
        )]);
        let dir = std::env::temp_dir().join(format!("prisplat_weights_{}", std::process::id()));
        let path = dir.join("w.safetensors");
        write_safetensors(&path, &tensors).unwrap();
        let good = std::fs::read(&path).unwrap();
        std::fs::remove_dir_all(&dir).ok();
        assert_eq!(parse_safetensors(&good, &path).unwrap(), tensors);
        for cut in 0..good.len() {
            let err = parse_safetensors(&good[..cut], &path)
                .unwrap_err()
                .to_string();
            assert!(err.contains("w.safetensors"), "cut {cut}: {err}");
        }
        let mut state = 0x2545_f491_4f6c_dd1du64;
        for _ in 0..300 {
            let mut bytes = good.clone();
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let at = (state as usize) % bytes.len();
            bytes[at] = (state >> 40) as u8;
            let _ = parse_safetensors(&bytes, &path);
        }
    }
}
