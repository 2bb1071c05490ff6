//! Minimal reader of uncompressed or deflated NumPy `.npz` archives (little-endian `f4`, `u1`,
//! `i8`/`i4` arrays, C order), enough for the gsplat test assets the benchmarks read. Only the
//! benchmarks need it (so `zip` is a dev-dependency); its unit tests run in the rasterizer test
//! binary (`tests/rasterizer/main.rs`).

use anyhow::{Context, Result, anyhow, bail};
use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

/// One array: shape and values widened to f64 (exact for the dtypes supported).
#[derive(Clone, Debug, PartialEq)]
pub struct NpyArray {
    /// Shape (empty for a scalar).
    pub shape: Vec<usize>,
    /// Values in C order.
    pub values: Vec<f64>,
}

/// Parses one `.npy` payload.
pub fn parse_npy(bytes: &[u8], name: &str) -> Result<NpyArray> {
    if bytes.len() < 10 || &bytes[0..6] != b"\x93NUMPY" {
        bail!("{name}: not a .npy array");
    }
    let major = bytes[6];
    let (header_len, start): (usize, usize) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        2 | 3 => bail!("{name}: truncated .npy header"),
        other => bail!("{name}: unsupported .npy version {other}"),
    };
    let header = std::str::from_utf8(
        bytes
            .get(start..start.saturating_add(header_len))
            .with_context(|| format!("{name}: truncated .npy header"))?,
    )
    .with_context(|| format!("{name}: the .npy header is not text"))?;
    let field = |key: &str| -> Result<&str> {
        let at = header
            .find(key)
            .ok_or_else(|| anyhow!("{name}: header lacks {key}"))?;
        Ok(&header[at + key.len()..])
    };
    let descr = field("'descr':")?.trim_start();
    let descr = descr.trim_start_matches('\'');
    let descr = &descr[..descr.find('\'').unwrap_or(0)];
    if field("'fortran_order':")?.trim_start().starts_with("True") {
        bail!("{name}: Fortran-order arrays are not supported");
    }
    let shape_text = field("'shape':")?;
    // The tuple after the key: its `)` searched after its `(` (a header with `)` first is an
    // error, not a slice out of order).
    let open = shape_text
        .find('(')
        .with_context(|| format!("{name}: header's shape has no `(`"))?;
    let inner = &shape_text[open + 1..];
    let shape_text = &inner[..inner
        .find(')')
        .with_context(|| format!("{name}: header's shape has no `)`"))?];
    let shape: Vec<usize> = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|e| anyhow!("{name}: shape `{s}`: {e}"))
        })
        .collect::<Result<_>>()?;
    let data = &bytes[start + header_len..];
    let count = shape
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .with_context(|| format!("{name}: shape {shape:?} overflows"))?;
    let values: Vec<f64> = match descr {
        "<f4" => data
            .chunks_exact(4)
            .take(count)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64)
            .collect(),
        "<f8" => data
            .chunks_exact(8)
            .take(count)
            .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
            .collect(),
        "|u1" => data.iter().take(count).map(|&b| b as f64).collect(),
        "|i1" => data.iter().take(count).map(|&b| b as i8 as f64).collect(),
        "<i4" => data
            .chunks_exact(4)
            .take(count)
            .map(|b| i32::from_le_bytes(b.try_into().unwrap()) as f64)
            .collect(),
        "<i8" => data
            .chunks_exact(8)
            .take(count)
            .map(|b| i64::from_le_bytes(b.try_into().unwrap()) as f64)
            .collect(),
        other => bail!("{name}: unsupported dtype {other}"),
    };
    if values.len() != count {
        bail!("{name}: expected {count} values, found {}", values.len());
    }
    Ok(NpyArray { shape, values })
}

/// All arrays of an `.npz` file, by name (without `.npy`).
pub fn read_npz(path: &Path) -> Result<BTreeMap<String, NpyArray>> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut archive = zip::ZipArchive::new(file)
        .with_context(|| format!("{}: not a zip/npz archive", path.display()))?;
    let mut out = BTreeMap::new();
    for i in 0..archive.len() {
        let mut entry = archive
            .by_index(i)
            .with_context(|| format!("{}: entry {i}", path.display()))?;
        let name = entry.name().trim_end_matches(".npy").to_string();
        let mut bytes = Vec::new();
        entry
            .read_to_end(&mut bytes)
            .with_context(|| format!("{}: reading {name}", path.display()))?;
        let array = parse_npy(&bytes, &format!("{}:{name}", path.display()))?;
        out.insert(name, array);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    // The benchmarks compile this module too, where no test runs.
    #[allow(unused_imports)]
    use super::*;

    /// A valid version-1 `.npy` of `[2, 3]` little-endian f32 values 0..6.
    fn sample() -> Vec<u8> {
        let mut header = "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }".to_string();
        while !(10 + header.len() + 1).is_multiple_of(64) {
            header.push(' ');
        }
        header.push('\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend((header.len() as u16).to_le_bytes());
        bytes.extend(header.as_bytes());
        for v in 0..6 {
            bytes.extend((v as f32).to_le_bytes());
        }
        bytes
    }

    #[test]
    fn a_valid_array_parses() {
        let a = parse_npy(&sample(), "x").unwrap();
        assert_eq!(a.shape, vec![2, 3]);
        assert_eq!(a.values, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    }

    #[test]
    fn truncated_and_random_bytes_are_errors_naming_the_array_never_panics() {
        let good = sample();
        for cut in 0..good.len() {
            let err = parse_npy(&good[..cut], "arr.npy").unwrap_err().to_string();
            assert!(err.contains("arr.npy"), "cut {cut}: {err}");
        }
        // Version 2 with a short header; a huge shape.
        let mut v2 = good[..11].to_vec();
        v2[6] = 2;
        assert!(parse_npy(&v2, "v2").unwrap_err().to_string().contains("v2"));
        let huge = String::from_utf8_lossy(&good)
            .replace("(2, 3)", "(99999999999, 99999999999)")
            .into_bytes();
        assert!(parse_npy(&huge, "huge").is_err());
        let reversed = String::from_utf8_lossy(&good)
            .replace("(2, 3)", ")2, 3(")
            .into_bytes();
        assert!(
            parse_npy(&reversed, "rev")
                .unwrap_err()
                .to_string()
                .contains("rev")
        );
        let mut state = 0x1234_5678_9abc_def0u64;
        for len in [0usize, 5, 11, 64, 300] {
            for _ in 0..50 {
                let mut bytes: Vec<u8> = (0..len)
                    .map(|_| {
                        state ^= state << 13;
                        state ^= state >> 7;
                        state ^= state << 17;
                        state as u8
                    })
                    .collect();
                if len >= 8 {
                    bytes[..6].copy_from_slice(b"\x93NUMPY");
                }
                let _ = parse_npy(&bytes, "random");
            }
        }
    }
}
