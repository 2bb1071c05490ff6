//! Minimal reader of uncompressed or deflated NumPy `.npz` archives (little-endian `f4`, `u1`,
//! `i8`/`i4` arrays, C order), enough for the gsplat test assets.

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
    let (header_len, start) = if major == 1 {
        (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10)
    } else {
        (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        )
    };
    let header = std::str::from_utf8(
        bytes
            .get(start..start + header_len)
            .context("truncated header")?,
    )?;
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
    let shape_text = &shape_text
        [shape_text.find('(').context("shape")? + 1..shape_text.find(')').context("shape")?];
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
    let count: usize = shape.iter().product();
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
