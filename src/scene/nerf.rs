//! NeRF / instant-ngp `transforms.json`: OpenGL camera-to-world matrices (x right, y up, z
//! backwards), intrinsics `fl_x, fl_y, cx, cy, w, h` (or `camera_angle_x`) and distortion
//! `k1, k2, p1, p2`, each either at the top level or per frame (per-frame values win).

use super::{Distortion, Scene, SceneError, SceneView, Split};
use crate::camera::Camera;
use glam::{Mat3, Vec3};
use serde_json::Value;
use std::path::Path;

/// Loads `transforms.json` (every view `Train` until a split rule runs; no points).
pub fn load(path: &Path) -> Result<Scene, SceneError> {
    let text = std::fs::read_to_string(path).map_err(|e| SceneError::io(path, e))?;
    let json: Value = serde_json::from_str(&text)
        .map_err(|e| SceneError::invalid(path, "json", e.to_string()))?;
    let root = path.parent().unwrap_or(Path::new("."));
    let frames = json
        .get("frames")
        .and_then(Value::as_array)
        .ok_or_else(|| SceneError::invalid(path, "frames", "missing or not a list"))?;
    let mut views = Vec::with_capacity(frames.len());
    for (i, frame) in frames.iter().enumerate() {
        let entry = |field: &str| format!("frames[{i}].{field}");
        // Per-frame value, else top-level value.
        let number = |key: &str| -> Result<Option<f64>, SceneError> {
            match frame.get(key).or_else(|| json.get(key)) {
                None | Some(Value::Null) => Ok(None),
                Some(v) => v.as_f64().map(Some).ok_or_else(|| {
                    SceneError::invalid(path, entry(key), format!("`{v}` is not a number"))
                }),
            }
        };
        let required = |key: &str| {
            number(key)?.ok_or_else(|| SceneError::invalid(path, entry(key), "missing"))
        };
        let file = frame
            .get("file_path")
            .and_then(Value::as_str)
            .ok_or_else(|| SceneError::invalid(path, entry("file_path"), "missing"))?;
        let mut image_path = root.join(file.trim_start_matches("./"));
        if image_path.extension().is_none() {
            image_path.set_extension("png"); // Blender-style paths omit the extension.
        }
        let width = required("w")?;
        let height = required("h")?;
        let fx = match number("fl_x")? {
            Some(f) => f,
            None => {
                let angle = required("camera_angle_x")?;
                0.5 * width / (0.5 * angle).tan()
            }
        };
        let fy = match number("fl_y")? {
            Some(f) => f,
            None => match number("camera_angle_y")? {
                Some(angle) => 0.5 * height / (0.5 * angle).tan(),
                None => fx,
            },
        };
        let cx = number("cx")?.unwrap_or(width / 2.0);
        let cy = number("cy")?.unwrap_or(height / 2.0);
        let distortion = Distortion {
            k1: number("k1")?.unwrap_or(0.0) as f32,
            k2: number("k2")?.unwrap_or(0.0) as f32,
            p1: number("p1")?.unwrap_or(0.0) as f32,
            p2: number("p2")?.unwrap_or(0.0) as f32,
        };
        let m = transform_matrix(path, frame, &entry("transform_matrix"))?;
        // OpenGL → OpenCV camera axes: negate the camera y and z columns.
        let col =
            |c: usize, sign: f32| Vec3::new(m[0][c] as f32, m[1][c] as f32, m[2][c] as f32) * sign;
        let world_from_camera = Mat3::from_cols(col(0, 1.0), col(1, -1.0), col(2, -1.0));
        let position = col(3, 1.0);
        let rotation = world_from_camera.transpose();
        let name = file.trim_start_matches("./").to_string();
        let camera = Camera {
            width: width.round() as u32,
            height: height.round() as u32,
            fx: fx as f32,
            fy: fy as f32,
            cx: cx as f32,
            cy: cy as f32,
            rotation,
            translation: -(rotation * position),
        };
        camera.validate().map_err(|e| {
            SceneError::invalid(path, format!("frames[{i}] ({name})"), e.to_string())
        })?;
        views.push(SceneView {
            name,
            image_path,
            camera,
            distortion,
            split: Split::Train,
        });
    }
    let scene = Scene {
        root: root.to_path_buf(),
        views,
        points: None,
    };
    scene.validate(path)?;
    Ok(scene)
}

/// The 4×4 (or 3×4: only the top three rows are read) `transform_matrix` of `frame`, finite;
/// errors name `path` and `entry`.
fn transform_matrix(path: &Path, frame: &Value, entry: &str) -> Result<[[f64; 4]; 4], SceneError> {
    let matrix = frame
        .get("transform_matrix")
        .and_then(Value::as_array)
        .ok_or_else(|| SceneError::invalid(path, entry, "missing"))?;
    let mut m = [[0.0f64; 4]; 4];
    let bad = || SceneError::invalid(path, entry, "must be a 4×4 (or 3×4) list of numbers");
    if matrix.len() < 3 {
        return Err(bad());
    }
    for (r, row) in matrix.iter().take(4).enumerate() {
        let row = row
            .as_array()
            .filter(|row| row.len() == 4)
            .ok_or_else(bad)?;
        for (c, v) in row.iter().enumerate() {
            m[r][c] = v.as_f64().ok_or_else(bad)?;
        }
    }
    if !m.iter().flatten().all(|v| v.is_finite()) {
        return Err(SceneError::invalid(
            path,
            entry,
            "holds NaN or infinite values",
        ));
    }
    Ok(m)
}

/// Writes a `transforms.json` for pinhole `views` (names relative to the file's folder), the
/// inverse of [`load`]. Used by the benchmark writer and tests.
pub fn write(path: &Path, views: &[(String, Camera)]) -> std::io::Result<()> {
    let frames: Vec<Value> = views
        .iter()
        .map(|(name, cam)| {
            let world_from_camera = cam.rotation.transpose();
            let c = cam.center();
            let col = |i: usize, s: f32| world_from_camera.col(i) * s;
            let (x, y, z) = (col(0, 1.0), col(1, -1.0), col(2, -1.0));
            serde_json::json!({
                "file_path": name,
                "w": cam.width, "h": cam.height,
                "fl_x": cam.fx, "fl_y": cam.fy, "cx": cam.cx, "cy": cam.cy,
                "transform_matrix": [
                    [x.x, y.x, z.x, c.x],
                    [x.y, y.y, z.y, c.y],
                    [x.z, y.z, z.z, c.z],
                    [0.0, 0.0, 0.0, 1.0]
                ]
            })
        })
        .collect();
    let json = serde_json::json!({ "frames": frames });
    let text = serde_json::to_string_pretty(&json).expect("JSON of numbers and strings");
    crate::image_io::write_atomic(path, text.as_bytes()).map_err(std::io::Error::other)
}
