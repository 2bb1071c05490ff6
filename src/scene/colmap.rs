//! COLMAP sparse models, binary (`*.bin`) and text (`*.txt`): cameras, images and points.
//!
//! Camera models read: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV (the perspective
//! models whose distortion [`Distortion`] represents exactly). Fisheye and thin-prism models are
//! rejected with an error naming the camera. Image poses are world-to-camera (qvec, tvec), the
//! OpenCV convention this crate uses, so no axis change is needed.

use super::{Distortion, PointCloud, Scene, SceneError, SceneView, Split};
use crate::camera::Camera;
use glam::{Mat3, Quat, Vec3};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Intrinsics of one COLMAP camera.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapCamera {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// `[fx, fy, cx, cy]` in pixels.
    pub intrinsics: [f32; 4],
    /// Lens distortion.
    pub distortion: Distortion,
}

/// One registered image of the model.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapImage {
    /// Rotation world → camera as a quaternion (w, x, y, z).
    pub qvec: [f64; 4],
    /// Translation world → camera.
    pub tvec: [f64; 3],
    /// Camera id.
    pub camera_id: u32,
    /// Image name (path relative to the image folder).
    pub name: String,
}

/// Model files found in a folder.
#[derive(Clone, Debug)]
pub struct ModelFiles {
    /// The folder holding cameras/images/points3D.
    pub dir: PathBuf,
    /// True for `.bin`, false for `.txt`.
    pub binary: bool,
}

/// Finds `sparse/0`, `sparse` or the folder itself holding `cameras.bin` or `cameras.txt`.
pub fn find_model(folder: &Path) -> Option<ModelFiles> {
    for dir in [
        folder.join("sparse/0"),
        folder.join("sparse"),
        folder.into(),
    ] {
        if dir.join("cameras.bin").is_file() {
            return Some(ModelFiles { dir, binary: true });
        }
        if dir.join("cameras.txt").is_file() {
            return Some(ModelFiles { dir, binary: false });
        }
    }
    None
}

/// Loads a model and turns it into a [`Scene`] whose images live in `image_dir`; `root` is the
/// scene folder recorded in the result. Every view is `Train` until a split rule runs.
pub fn load(model: &ModelFiles, image_dir: &Path, root: &Path) -> Result<Scene, SceneError> {
    let ext = if model.binary { "bin" } else { "txt" };
    let cameras_path = model.dir.join(format!("cameras.{ext}"));
    let images_path = model.dir.join(format!("images.{ext}"));
    let points_path = model.dir.join(format!("points3D.{ext}"));
    let (cameras, images) = if model.binary {
        (
            read_cameras_bin(&cameras_path)?,
            read_images_bin(&images_path)?,
        )
    } else {
        (
            read_cameras_txt(&cameras_path)?,
            read_images_txt(&images_path)?,
        )
    };
    let points = if points_path.is_file() {
        Some(if model.binary {
            read_points_bin(&points_path)?
        } else {
            read_points_txt(&points_path)?
        })
    } else {
        None
    };
    let mut views = Vec::with_capacity(images.len());
    for image in images {
        let cam = cameras.get(&image.camera_id).ok_or_else(|| {
            SceneError::invalid(
                &images_path,
                format!("image {}", image.name),
                format!(
                    "camera id {} does not exist in {}",
                    image.camera_id,
                    cameras_path.display()
                ),
            )
        })?;
        let [w, x, y, z] = image.qvec;
        let norm = (w * w + x * x + y * y + z * z).sqrt();
        if !(norm.is_finite() && norm > 0.0 && image.tvec.iter().all(|v| v.is_finite())) {
            return Err(SceneError::invalid(
                &images_path,
                format!("image {}", image.name),
                format!(
                    "pose is not finite or has a zero quaternion (qvec {:?}, tvec {:?})",
                    image.qvec, image.tvec
                ),
            ));
        }
        let q = Quat::from_xyzw(
            (x / norm) as f32,
            (y / norm) as f32,
            (z / norm) as f32,
            (w / norm) as f32,
        );
        let [fx, fy, cx, cy] = cam.intrinsics;
        let camera = Camera {
            width: cam.width,
            height: cam.height,
            fx,
            fy,
            cx,
            cy,
            rotation: Mat3::from_quat(q),
            translation: Vec3::new(
                image.tvec[0] as f32,
                image.tvec[1] as f32,
                image.tvec[2] as f32,
            ),
        };
        views.push(SceneView {
            image_path: image_dir.join(&image.name),
            name: image.name,
            camera,
            distortion: cam.distortion,
            split: Split::Train,
        });
    }
    let scene = Scene {
        root: root.to_path_buf(),
        views,
        points,
    };
    scene.validate(&images_path)?;
    Ok(scene)
}

/// Maps COLMAP model parameters to pinhole intrinsics and distortion.
fn camera_from_params(
    path: &Path,
    id: u32,
    model: &str,
    size: [u32; 2],
    p: &[f64],
) -> Result<ColmapCamera, SceneError> {
    let entry = || format!("camera {id}");
    let expected = match model {
        "SIMPLE_PINHOLE" => 3,
        "PINHOLE" | "SIMPLE_RADIAL" => 4,
        "RADIAL" => 5,
        "OPENCV" => 8,
        other => {
            return Err(SceneError::invalid(
                path,
                entry(),
                format!(
                    "camera model {other} is not supported (supported: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV)"
                ),
            ));
        }
    };
    if p.len() != expected {
        return Err(SceneError::invalid(
            path,
            entry(),
            format!("{model} needs {expected} parameters, found {}", p.len()),
        ));
    }
    if let Some(bad) = p.iter().find(|v| !v.is_finite()) {
        return Err(SceneError::invalid(
            path,
            entry(),
            format!("parameter {bad} is not finite"),
        ));
    }
    let f = |i: usize| p[i] as f32;
    let (intrinsics, distortion) = match model {
        "SIMPLE_PINHOLE" => ([f(0), f(0), f(1), f(2)], Distortion::default()),
        "PINHOLE" => ([f(0), f(1), f(2), f(3)], Distortion::default()),
        "SIMPLE_RADIAL" => (
            [f(0), f(0), f(1), f(2)],
            Distortion {
                k1: f(3),
                ..Distortion::default()
            },
        ),
        "RADIAL" => (
            [f(0), f(0), f(1), f(2)],
            Distortion {
                k1: f(3),
                k2: f(4),
                ..Distortion::default()
            },
        ),
        _ => (
            [f(0), f(1), f(2), f(3)],
            Distortion {
                k1: f(4),
                k2: f(5),
                p1: f(6),
                p2: f(7),
            },
        ),
    };
    if size[0] == 0 || size[1] == 0 {
        return Err(SceneError::invalid(
            path,
            entry(),
            format!("image size {}x{} is empty", size[0], size[1]),
        ));
    }
    Ok(ColmapCamera {
        width: size[0],
        height: size[1],
        intrinsics,
        distortion,
    })
}

/// COLMAP's numeric model ids (`colmap/src/colmap/sensor/models.h`) and parameter counts.
fn model_name(id: i32) -> Option<(&'static str, usize)> {
    Some(match id {
        0 => ("SIMPLE_PINHOLE", 3),
        1 => ("PINHOLE", 4),
        2 => ("SIMPLE_RADIAL", 4),
        3 => ("RADIAL", 5),
        4 => ("OPENCV", 8),
        5 => ("OPENCV_FISHEYE", 8),
        6 => ("FULL_OPENCV", 12),
        7 => ("FOV", 5),
        8 => ("SIMPLE_RADIAL_FISHEYE", 4),
        9 => ("RADIAL_FISHEYE", 5),
        10 => ("THIN_PRISM_FISHEYE", 12),
        11 => ("RAD_TAN_THIN_PRISM_FISHEYE", 16),
        _ => return None,
    })
}

/// Little-endian reader over a whole file that reports truncation with the file name.
struct BinReader<'a> {
    path: &'a Path,
    bytes: Vec<u8>,
    pos: usize,
}

impl<'a> BinReader<'a> {
    fn open(path: &'a Path) -> Result<Self, SceneError> {
        let bytes = std::fs::read(path).map_err(|e| SceneError::io(path, e))?;
        Ok(Self {
            path,
            bytes,
            pos: 0,
        })
    }

    fn take<const N: usize>(&mut self, what: &str) -> Result<[u8; N], SceneError> {
        let end = self.pos + N;
        let slice = self.bytes.get(self.pos..end).ok_or_else(|| {
            SceneError::invalid(
                self.path,
                what.to_string(),
                format!(
                    "file ends at byte {} (truncated or not a COLMAP model)",
                    self.bytes.len()
                ),
            )
        })?;
        self.pos = end;
        Ok(slice.try_into().expect("slice length is N"))
    }

    fn u64(&mut self, what: &str) -> Result<u64, SceneError> {
        Ok(u64::from_le_bytes(self.take(what)?))
    }
    fn i32(&mut self, what: &str) -> Result<i32, SceneError> {
        Ok(i32::from_le_bytes(self.take(what)?))
    }
    fn f64(&mut self, what: &str) -> Result<f64, SceneError> {
        Ok(f64::from_le_bytes(self.take(what)?))
    }
    fn u8(&mut self, what: &str) -> Result<u8, SceneError> {
        Ok(self.take::<1>(what)?[0])
    }
    fn skip(&mut self, n: usize, what: &str) -> Result<(), SceneError> {
        if self.pos + n > self.bytes.len() {
            return Err(SceneError::invalid(
                self.path,
                what.to_string(),
                "file is truncated",
            ));
        }
        self.pos += n;
        Ok(())
    }
    fn cstring(&mut self, what: &str) -> Result<String, SceneError> {
        let rest = &self.bytes[self.pos..];
        let len = rest.iter().position(|&b| b == 0).ok_or_else(|| {
            SceneError::invalid(self.path, what.to_string(), "unterminated image name")
        })?;
        let name = String::from_utf8_lossy(&rest[..len]).into_owned();
        self.pos += len + 1;
        Ok(name)
    }
    /// A record count, checked against the bytes left so corrupt files fail fast.
    fn count(&mut self, what: &str, min_record: usize) -> Result<usize, SceneError> {
        let n = self.u64(what)? as usize;
        let left = self.bytes.len() - self.pos;
        if n.saturating_mul(min_record) > left {
            return Err(SceneError::invalid(
                self.path,
                what.to_string(),
                format!("claims {n} records but only {left} bytes follow"),
            ));
        }
        Ok(n)
    }
}

/// Reads `cameras.bin`.
pub fn read_cameras_bin(path: &Path) -> Result<HashMap<u32, ColmapCamera>, SceneError> {
    let mut r = BinReader::open(path)?;
    let n = r.count("header", 24)?;
    let mut out = HashMap::with_capacity(n);
    for i in 0..n {
        let what = format!("camera record {i}");
        let id = r.i32(&what)? as u32;
        let model_id = r.i32(&what)?;
        let width = r.u64(&what)?;
        let height = r.u64(&what)?;
        let (name, count) = model_name(model_id).ok_or_else(|| {
            SceneError::invalid(
                path,
                format!("camera {id}"),
                format!("unknown model id {model_id}"),
            )
        })?;
        let params = (0..count)
            .map(|_| r.f64(&what))
            .collect::<Result<Vec<_>, _>>()?;
        let size = [
            u32::try_from(width).unwrap_or(0),
            u32::try_from(height).unwrap_or(0),
        ];
        let camera = camera_from_params(path, id, name, size, &params)?;
        if out.insert(id, camera).is_some() {
            return Err(duplicate(path, "camera", id as u64));
        }
    }
    Ok(out)
}

/// The error for a second record with the same id (it would silently replace the first).
fn duplicate(path: &Path, what: &str, id: u64) -> SceneError {
    SceneError::invalid(
        path,
        format!("{what} {id}"),
        format!("duplicate {what} id {id}: every {what} needs its own id"),
    )
}

/// Reads `images.bin` (2D observations are skipped).
pub fn read_images_bin(path: &Path) -> Result<Vec<ColmapImage>, SceneError> {
    let mut r = BinReader::open(path)?;
    let n = r.count("header", 64)?;
    let mut out = Vec::with_capacity(n);
    let mut seen = std::collections::HashSet::new();
    for i in 0..n {
        let what = format!("image record {i}");
        let image_id = r.i32(&what)?;
        if !seen.insert(image_id) {
            return Err(duplicate(path, "image", image_id as u32 as u64));
        }
        let mut qvec = [0.0; 4];
        for q in &mut qvec {
            *q = r.f64(&what)?;
        }
        let mut tvec = [0.0; 3];
        for t in &mut tvec {
            *t = r.f64(&what)?;
        }
        let camera_id = r.i32(&what)? as u32;
        let name = r.cstring(&what)?;
        let observations = r.u64(&what)? as usize;
        r.skip(observations.saturating_mul(24), &format!("image {name}"))?;
        out.push(ColmapImage {
            qvec,
            tvec,
            camera_id,
            name,
        });
    }
    Ok(out)
}

/// Reads `points3D.bin` (tracks are skipped).
pub fn read_points_bin(path: &Path) -> Result<PointCloud, SceneError> {
    let mut r = BinReader::open(path)?;
    let n = r.count("header", 43)?;
    let mut cloud = PointCloud::default();
    for i in 0..n {
        let what = format!("point record {i}");
        let _id = r.u64(&what)?;
        let xyz = [r.f64(&what)?, r.f64(&what)?, r.f64(&what)?];
        let rgb = [r.u8(&what)?, r.u8(&what)?, r.u8(&what)?];
        let _error = r.f64(&what)?;
        let track = r.u64(&what)? as usize;
        r.skip(track.saturating_mul(8), &what)?;
        cloud.positions.push(xyz.map(|v| v as f32));
        cloud.colors.push(rgb.map(|v| v as f32 / 255.0));
    }
    Ok(cloud)
}

/// Non-comment, non-empty lines of a text model file with their 1-based line numbers.
fn text_lines(path: &Path) -> Result<Vec<(usize, String)>, SceneError> {
    let text = std::fs::read_to_string(path).map_err(|e| SceneError::io(path, e))?;
    Ok(text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim().to_string()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
        .collect())
}

fn parse<T: std::str::FromStr>(
    path: &Path,
    line: usize,
    field: &str,
    s: Option<&str>,
) -> Result<T, SceneError> {
    let s = s.ok_or_else(|| {
        SceneError::invalid(path, format!("line {line}"), format!("missing {field}"))
    })?;
    s.parse().map_err(|_| {
        SceneError::invalid(
            path,
            format!("line {line}"),
            format!("{field} `{s}` is not a number"),
        )
    })
}

/// Reads `cameras.txt`: `CAMERA_ID MODEL WIDTH HEIGHT PARAMS...`.
pub fn read_cameras_txt(path: &Path) -> Result<HashMap<u32, ColmapCamera>, SceneError> {
    let mut out = HashMap::new();
    for (line, text) in text_lines(path)? {
        let mut it = text.split_whitespace();
        let id: u32 = parse(path, line, "CAMERA_ID", it.next())?;
        let model = it.next().unwrap_or_default().to_string();
        let width: u32 = parse(path, line, "WIDTH", it.next())?;
        let height: u32 = parse(path, line, "HEIGHT", it.next())?;
        let params = it
            .map(|s| parse::<f64>(path, line, "PARAMS", Some(s)))
            .collect::<Result<Vec<_>, _>>()?;
        let camera = camera_from_params(path, id, &model, [width, height], &params)?;
        if out.insert(id, camera).is_some() {
            return Err(duplicate(path, "camera", id as u64));
        }
    }
    Ok(out)
}

/// Reads `images.txt`: pairs of lines, the pose line then the 2D points line (skipped). The
/// points line may be empty, so lines are taken from the raw file, not the filtered list.
pub fn read_images_txt(path: &Path) -> Result<Vec<ColmapImage>, SceneError> {
    let text = std::fs::read_to_string(path).map_err(|e| SceneError::io(path, e))?;
    let mut out = Vec::new();
    let mut seen = std::collections::HashSet::new();
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim_start().starts_with('#'));
    while let Some((i, l)) = lines.next() {
        if l.trim().is_empty() {
            continue;
        }
        let line = i + 1;
        let mut it = l.split_whitespace();
        let image_id: u32 = parse(path, line, "IMAGE_ID", it.next())?;
        if !seen.insert(image_id) {
            return Err(duplicate(path, "image", image_id as u64));
        }
        let mut qvec = [0.0; 4];
        for (q, field) in qvec.iter_mut().zip(["QW", "QX", "QY", "QZ"]) {
            *q = parse(path, line, field, it.next())?;
        }
        let mut tvec = [0.0; 3];
        for (t, field) in tvec.iter_mut().zip(["TX", "TY", "TZ"]) {
            *t = parse(path, line, field, it.next())?;
        }
        let camera_id = parse(path, line, "CAMERA_ID", it.next())?;
        let name = it.collect::<Vec<_>>().join(" ");
        if name.is_empty() {
            return Err(SceneError::invalid(
                path,
                format!("line {line}"),
                "missing NAME",
            ));
        }
        lines.next(); // POINTS2D line
        out.push(ColmapImage {
            qvec,
            tvec,
            camera_id,
            name,
        });
    }
    Ok(out)
}

/// Reads `points3D.txt`: `POINT3D_ID X Y Z R G B ERROR TRACK...`.
pub fn read_points_txt(path: &Path) -> Result<PointCloud, SceneError> {
    let mut cloud = PointCloud::default();
    for (line, text) in text_lines(path)? {
        let mut it = text.split_whitespace();
        let _id: u64 = parse(path, line, "POINT3D_ID", it.next())?;
        let mut xyz = [0.0f32; 3];
        for (v, field) in xyz.iter_mut().zip(["X", "Y", "Z"]) {
            *v = parse::<f64>(path, line, field, it.next())? as f32;
        }
        let mut rgb = [0.0f32; 3];
        for (v, field) in rgb.iter_mut().zip(["R", "G", "B"]) {
            *v = parse::<u8>(path, line, field, it.next())? as f32 / 255.0;
        }
        cloud.positions.push(xyz);
        cloud.colors.push(rgb);
    }
    Ok(cloud)
}

/// Writes a text model (cameras.txt, images.txt, points3D.txt) into `dir`: PINHOLE cameras, one
/// per view, with the views' poses. Used by the benchmark writer and by tests to build layouts.
pub fn write_text_model(
    dir: &Path,
    views: &[(String, Camera)],
    points: &PointCloud,
) -> std::io::Result<()> {
    use std::fmt::Write;
    std::fs::create_dir_all(dir)?;
    let mut cameras = String::from("# CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]\n");
    let mut images = String::from("# IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME\n# POINTS2D[]\n");
    for (i, (name, cam)) in views.iter().enumerate() {
        let id = i + 1;
        let _ = writeln!(
            cameras,
            "{id} PINHOLE {} {} {} {} {} {}",
            cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy
        );
        let q = Quat::from_mat3(&cam.rotation);
        let t = cam.translation;
        let _ = writeln!(
            images,
            "{id} {} {} {} {} {} {} {} {id} {name}\n",
            q.w, q.x, q.y, q.z, t.x, t.y, t.z
        );
    }
    let mut pts = String::from("# POINT3D_ID X Y Z R G B ERROR TRACK[]\n");
    for (i, (p, c)) in points.positions.iter().zip(&points.colors).enumerate() {
        let rgb = c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8);
        let _ = writeln!(
            pts,
            "{} {} {} {} {} {} {} 0",
            i + 1,
            p[0],
            p[1],
            p[2],
            rgb[0],
            rgb[1],
            rgb[2]
        );
    }
    let write = |name: &str, text: &str| {
        crate::image_io::write_atomic(&dir.join(name), text.as_bytes())
            .map_err(std::io::Error::other)
    };
    write("cameras.txt", &cameras)?;
    write("images.txt", &images)?;
    write("points3D.txt", &pts)
}
