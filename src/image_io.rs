//! Image files: `[H,W,C]` f32 tensors in [0,1] ↔ 8-bit PNG, written atomically.

use anyhow::{Context, Result};
use burn::tensor::Tensor;
use std::path::Path;

/// Writes bytes to `path` atomically (temporary file in the same folder, fsync, rename), so a
/// crash never leaves a truncated file in place of an earlier good one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let name = path.file_name().context("output path has no file name")?;
    let tmp = dir.join(format!(
        ".{}.tmp{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let written = (|| -> Result<()> {
        let mut file =
            std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        file.write_all(bytes)
            .with_context(|| format!("writing {}", tmp.display()))?;
        file.sync_all()
            .with_context(|| format!("syncing {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("renaming into {}", path.display()))
    })();
    if written.is_err() {
        // Never leave the temporary file behind; the earlier file at `path` is untouched.
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// Converts an `[H,W,3]` or `[H,W,4]` tensor in [0,1] to an 8-bit image (values clamped).
pub fn tensor_to_rgba8(image: Tensor<3>) -> Result<image::RgbaImage> {
    let [h, w, c] = image.dims();
    anyhow::ensure!(c == 3 || c == 4, "expected 3 or 4 channels, got {c}");
    let data: Vec<f32> = image
        .into_data()
        .convert::<f32>()
        .try_into_vec()
        .map_err(|e| anyhow::anyhow!("reading image tensor: {e:?}"))?;
    let mut out = image::RgbaImage::new(w as u32, h as u32);
    for (i, px) in out.pixels_mut().enumerate() {
        let v = |k: usize| (data[i * c + k].clamp(0.0, 1.0) * 255.0).round() as u8;
        *px = image::Rgba([v(0), v(1), v(2), if c == 4 { v(3) } else { 255 }]);
    }
    Ok(out)
}

/// Saves an `[H,W,3|4]` tensor as PNG, atomically.
pub fn save_png(image: Tensor<3>, path: &Path) -> Result<()> {
    let rgba = tensor_to_rgba8(image)?;
    let mut bytes = Vec::new();
    rgba.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .context("encoding PNG")?;
    write_atomic(path, &bytes)
}

#[cfg(test)]
mod atomic_tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let dir = std::env::temp_dir().join(format!("prisplat_atomic_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        // The rename fails: the target is a non-empty directory.
        let target = dir.join("out");
        std::fs::create_dir_all(target.join("inside")).unwrap();
        assert!(write_atomic(&target, b"new").is_err());
        let left: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .collect();
        assert_eq!(left, vec!["out".to_string()], "temporary file left behind");
        // A normal write replaces the file whole.
        let file = dir.join("f.txt");
        write_atomic(&file, b"one").unwrap();
        write_atomic(&file, b"two").unwrap();
        assert_eq!(std::fs::read(&file).unwrap(), b"two");
        std::fs::remove_dir_all(&dir).ok();
    }
}
