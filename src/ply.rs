//! The standard 3DGS PLY (Inria `save_ply`), which common splat viewers open: binary little
//! endian, one `vertex` element with `x y z nx ny nz f_dc_0..2 f_rest_0.. opacity scale_0..2
//! rot_0..3`, opacity as a logit, scales as logs, rotation (w, x, y, z). `f_rest` is channel-major
//! (all of red's higher-band coefficients first), as Inria's `features_rest.transpose(1, 2)`.

use crate::gaussians::{GaussianData, MAX_SH_DEGREE, sh_coeff_count};
use anyhow::{Context, Result, bail, ensure};
use std::path::Path;

/// Property names in file order for SH degree `degree`.
fn property_names(degree: u32) -> Vec<String> {
    let rest = (sh_coeff_count(degree) - 1) * 3;
    let mut names: Vec<String> = [
        "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    names.extend((0..rest).map(|i| format!("f_rest_{i}")));
    names.push("opacity".into());
    names.extend((0..3).map(|i| format!("scale_{i}")));
    names.extend((0..4).map(|i| format!("rot_{i}")));
    names
}

/// Encodes Gaussians as a PLY file's bytes.
pub fn to_ply_bytes(data: &GaussianData) -> Vec<u8> {
    let names = property_names(data.sh_degree);
    let k = sh_coeff_count(data.sh_degree);
    let mut out = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\n",
        data.len()
    )
    .into_bytes();
    for name in &names {
        out.extend(format!("property float {name}\n").bytes());
    }
    out.extend(b"end_header\n");
    out.reserve(data.len() * names.len() * 4);
    for i in 0..data.len() {
        let mut row: Vec<f32> = Vec::with_capacity(names.len());
        row.extend(&data.means[i * 3..i * 3 + 3]);
        row.extend([0.0; 3]);
        let sh = &data.sh_coeffs[i * k * 3..(i + 1) * k * 3];
        row.extend(&sh[..3]);
        for c in 0..3 {
            row.extend((1..k).map(|j| sh[j * 3 + c]));
        }
        row.push(data.opacity_logits[i]);
        row.extend(&data.log_scales[i * 3..i * 3 + 3]);
        row.extend(&data.quats[i * 4..i * 4 + 4]);
        for v in row {
            out.extend(v.to_le_bytes());
        }
    }
    out
}

/// Writes a PLY file atomically.
pub fn write_ply(path: &Path, data: &GaussianData) -> Result<()> {
    crate::image_io::write_atomic(path, &to_ply_bytes(data))
}

/// Reads a 3DGS PLY (binary little endian, float properties; the SH degree follows from the
/// number of `f_rest_*` properties). Errors name the file and the property or line at fault.
pub fn read_ply(path: &Path) -> Result<GaussianData> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    parse_ply(&bytes, path)
}

/// [`read_ply`] of bytes already read from `path` (named in errors).
pub fn parse_ply(bytes: &[u8], path: &Path) -> Result<GaussianData> {
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .with_context(|| format!("{}: no `end_header` line: not a PLY file", path.display()))?;
    let header = std::str::from_utf8(&bytes[..end])
        .with_context(|| format!("{}: header is not text", path.display()))?;
    let mut lines = header.lines();
    ensure!(
        lines.next() == Some("ply"),
        "{}: does not start with `ply`",
        path.display()
    );
    let mut count = None;
    let mut properties: Vec<String> = Vec::new();
    let mut in_vertex = false;
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", "binary_little_endian", _] => {}
            ["format", other, _] => bail!(
                "{}: format `{other}` is not supported (binary_little_endian only)",
                path.display()
            ),
            ["element", "vertex", n] => {
                count = Some(
                    n.parse::<usize>()
                        .with_context(|| format!("{}: bad vertex count `{n}`", path.display()))?,
                );
                in_vertex = true;
            }
            ["element", ..] => in_vertex = false,
            ["property", ty, name] if in_vertex => {
                ensure!(
                    *ty == "float",
                    "{}: property `{name}` has type {ty}, expected float",
                    path.display()
                );
                properties.push(name.to_string());
            }
            _ => {}
        }
    }
    let n = count.with_context(|| format!("{}: no `element vertex`", path.display()))?;
    let rest = properties
        .iter()
        .filter(|p| p.starts_with("f_rest_"))
        .count();
    let degree = (0..=MAX_SH_DEGREE)
        .find(|&d| (sh_coeff_count(d) - 1) * 3 == rest)
        .with_context(|| {
            format!(
                "{}: {rest} f_rest properties match no SH degree",
                path.display()
            )
        })?;
    let column = |name: &str| -> Result<usize> {
        properties
            .iter()
            .position(|p| p == name)
            .with_context(|| format!("{}: property `{name}` is missing", path.display()))
    };
    let stride = properties.len();
    let body = &bytes[end + 11..];
    let needed = n
        .checked_mul(stride)
        .and_then(|v| v.checked_mul(4))
        .with_context(|| {
            format!(
                "{}: {n} vertices of {stride} properties overflow the address space",
                path.display()
            )
        })?;
    ensure!(
        body.len() >= needed,
        "{}: {} bytes of vertex data, {needed} expected for {n} vertices",
        path.display(),
        body.len(),
    );
    let value = |i: usize, c: usize| {
        let o = (i * stride + c) * 4;
        f32::from_le_bytes([body[o], body[o + 1], body[o + 2], body[o + 3]])
    };
    let k = sh_coeff_count(degree);
    let cols = |names: &[String]| names.iter().map(|s| column(s)).collect::<Result<Vec<_>>>();
    let xyz = cols(&["x", "y", "z"].map(String::from))?;
    let dc = cols(&["f_dc_0", "f_dc_1", "f_dc_2"].map(String::from))?;
    let rest_cols = cols(&(0..rest).map(|i| format!("f_rest_{i}")).collect::<Vec<_>>())?;
    let opacity = column("opacity")?;
    let scale = cols(&(0..3).map(|i| format!("scale_{i}")).collect::<Vec<_>>())?;
    let rot = cols(&(0..4).map(|i| format!("rot_{i}")).collect::<Vec<_>>())?;
    let mut data = GaussianData::with_capacity(n, degree);
    for i in 0..n {
        data.means.extend(xyz.iter().map(|&c| value(i, c)));
        let mut sh = vec![0.0f32; k * 3];
        for c in 0..3 {
            sh[c] = value(i, dc[c]);
            for j in 1..k {
                sh[j * 3 + c] = value(i, rest_cols[c * (k - 1) + j - 1]);
            }
        }
        data.sh_coeffs.extend(sh);
        data.opacity_logits.push(value(i, opacity));
        data.log_scales.extend(scale.iter().map(|&c| value(i, c)));
        data.quats.extend(rot.iter().map(|&c| value(i, c)));
    }
    data.validate()
        .with_context(|| format!("{}: invalid Gaussian values", path.display()))?;
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_exact() {
        let data = crate::synthetic::random_gaussians(37, 3, 5);
        let dir = std::env::temp_dir().join(format!("prisplat_ply_{}", std::process::id()));
        let path = dir.join("x.ply");
        write_ply(&path, &data).unwrap();
        let back = read_ply(&path).unwrap();
        assert_eq!(back, data);
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn truncated_random_and_huge_inputs_are_errors_never_panics() {
        let data = crate::synthetic::random_gaussians(3, 1, 2);
        let good = to_ply_bytes(&data);
        let name = Path::new("fuzz.ply");
        for cut in 0..good.len() {
            let err = parse_ply(&good[..cut], name).unwrap_err().to_string();
            assert!(err.contains("fuzz.ply"), "cut {cut}: {err}");
        }
        let huge = String::from_utf8_lossy(&good)
            .replace("element vertex 3", "element vertex 18446744073709551615")
            .into_bytes();
        let err = parse_ply(&huge, name).unwrap_err().to_string();
        assert!(err.contains("overflow"), "{err}");
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..200 {
            let mut bytes = good.clone();
            for _ in 0..8 {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let at = (state as usize) % bytes.len();
                bytes[at] = (state >> 32) as u8;
            }
            let _ = parse_ply(&bytes, name);
        }
    }

    #[test]
    fn truncated_file_is_reported() {
        let data = crate::synthetic::random_gaussians(5, 1, 1);
        let mut bytes = to_ply_bytes(&data);
        bytes.truncate(bytes.len() - 7);
        let dir = std::env::temp_dir().join(format!("prisplat_ply_t_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.ply");
        std::fs::write(&path, bytes).unwrap();
        let err = read_ply(&path).unwrap_err().to_string();
        assert!(err.contains("bad.ply") && err.contains("bytes"), "{err}");
        std::fs::remove_dir_all(dir).ok();
    }
}
