//! Pinhole cameras in one convention: OpenCV axes (x right, y down, z forward), stored as the
//! world-to-camera rigid transform `p_cam = R · p_world + t`. Other conventions (OpenGL
//! camera-to-world of transforms.json, COLMAP quaternions) are converted at load time.

use glam::{Mat3, Quat, Vec3};

/// A pinhole camera with image size and world-to-camera pose.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels (pixel centres sit at `i + 0.5`).
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
    /// Rotation part `R` of world-to-camera.
    pub rotation: Mat3,
    /// Translation part `t` of world-to-camera.
    pub translation: Vec3,
}

/// Why a camera was rejected.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CameraError {
    /// Width or height is zero.
    #[error("camera image size {width}x{height} must be at least 1x1")]
    EmptyImage {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// A field is NaN, infinite or out of range.
    #[error("camera field `{field}` is invalid: {value}")]
    InvalidField {
        /// Field name.
        field: &'static str,
        /// Offending value, formatted.
        value: String,
    },
    /// The rotation is not orthonormal with determinant +1.
    #[error("camera rotation is not a rotation matrix (|RᵀR − I| = {error:.3e}, det = {det:.4})")]
    NotARotation {
        /// Largest deviation of RᵀR from identity.
        error: f32,
        /// Determinant.
        det: f32,
    },
}

/// Largest |RᵀR − I| entry accepted as a rotation (f32 round-off of composed poses).
const ROTATION_TOLERANCE: f32 = 1e-3;

impl Camera {
    /// A camera from its camera-to-world pose: `rotation_wxyz` rotates camera axes into the
    /// world (unit quaternion w, x, y, z; normalised here), `position` is the camera centre.
    pub fn from_camera_to_world(
        intrinsics: [f32; 4],
        size: [u32; 2],
        rotation_wxyz: [f32; 4],
        position: Vec3,
    ) -> Self {
        let [w, x, y, z] = rotation_wxyz;
        let world_from_camera = Mat3::from_quat(Quat::from_xyzw(x, y, z, w).normalize());
        let rotation = world_from_camera.transpose();
        let [fx, fy, cx, cy] = intrinsics;
        Self {
            width: size[0],
            height: size[1],
            fx,
            fy,
            cx,
            cy,
            rotation,
            translation: -(rotation * position),
        }
    }

    /// Camera centre in world coordinates, `−Rᵀ t`.
    pub fn center(&self) -> Vec3 {
        -(self.rotation.transpose() * self.translation)
    }

    /// Unit forward (camera +z) axis in world coordinates.
    pub fn forward(&self) -> Vec3 {
        self.rotation.transpose().col(2)
    }

    /// Checks sizes, intrinsics and that the rotation is a proper rotation.
    pub fn validate(&self) -> Result<(), CameraError> {
        if self.width == 0 || self.height == 0 {
            return Err(CameraError::EmptyImage {
                width: self.width,
                height: self.height,
            });
        }
        for (field, value) in [("fx", self.fx), ("fy", self.fy)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(CameraError::InvalidField {
                    field,
                    value: value.to_string(),
                });
            }
        }
        for (field, value) in [("cx", self.cx), ("cy", self.cy)] {
            if !value.is_finite() {
                return Err(CameraError::InvalidField {
                    field,
                    value: value.to_string(),
                });
            }
        }
        if !self.translation.is_finite() {
            return Err(CameraError::InvalidField {
                field: "translation",
                value: format!("{:?}", self.translation),
            });
        }
        if !self.rotation.is_finite() {
            return Err(CameraError::InvalidField {
                field: "rotation",
                value: format!("{:?}", self.rotation),
            });
        }
        let gram = self.rotation.transpose() * self.rotation - Mat3::IDENTITY;
        let error = gram
            .to_cols_array()
            .iter()
            .fold(0.0f32, |m, v| m.max(v.abs()));
        let det = self.rotation.determinant();
        if error > ROTATION_TOLERANCE || (det - 1.0).abs() > ROTATION_TOLERANCE {
            return Err(CameraError::NotARotation { error, det });
        }
        Ok(())
    }

    /// The pixel a world point projects to, as (row-major index `v·W + u`, camera-space depth in
    /// world units), if the point is in front of the camera (depth > `min_depth`) and lands
    /// inside the image. Pixel centres sit at i + 0.5, so pixel i covers [i, i + 1); no lens
    /// distortion (images are undistorted at load).
    pub fn pixel_of(&self, world: Vec3, min_depth: f32) -> Option<(usize, f32)> {
        let p = self.rotation * world + self.translation;
        if p.z <= min_depth {
            return None;
        }
        let u = (self.fx * p.x / p.z + self.cx).floor();
        let v = (self.fy * p.y / p.z + self.cy).floor();
        let inside = u >= 0.0 && v >= 0.0 && u < self.width as f32 && v < self.height as f32;
        inside.then(|| (v as usize * self.width as usize + u as usize, p.z))
    }

    /// Number of pixels, `width × height`.
    pub fn num_pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_project_to_the_pixel_that_covers_them() {
        let cam = Camera::from_camera_to_world(
            [10.0, 10.0, 4.0, 3.0],
            [8, 6],
            [1.0, 0.0, 0.0, 0.0],
            Vec3::ZERO,
        );
        // (x, y, z) = (0.05, −0.05, 1) → (u, v) = (4.5, 2.5): pixel (4, 2).
        assert_eq!(
            cam.pixel_of(Vec3::new(0.05, -0.05, 1.0), 0.0),
            Some((2 * 8 + 4, 1.0))
        );
        assert_eq!(cam.pixel_of(Vec3::new(0.0, 0.0, -1.0), 0.0), None, "behind");
        assert_eq!(
            cam.pixel_of(Vec3::new(10.0, 0.0, 1.0), 0.0),
            None,
            "outside"
        );
    }

    #[test]
    fn centre_round_trips_through_the_pose() {
        let cam = Camera::from_camera_to_world(
            [50.0, 50.0, 32.0, 24.0],
            [64, 48],
            [0.9, 0.1, -0.3, 0.2],
            Vec3::new(0.5, -1.0, 3.0),
        );
        assert!((cam.center() - Vec3::new(0.5, -1.0, 3.0)).length() < 1e-5);
        assert!(cam.validate().is_ok());
        assert!((cam.forward().length() - 1.0).abs() < 1e-5);
    }

    #[test]
    fn bad_fields_are_named() {
        let mut cam = Camera::from_camera_to_world(
            [50.0, 50.0, 32.0, 24.0],
            [64, 48],
            [1.0, 0.0, 0.0, 0.0],
            Vec3::ZERO,
        );
        cam.fy = f32::NAN;
        assert!(matches!(
            cam.validate(),
            Err(CameraError::InvalidField { field: "fy", .. })
        ));
        cam.fy = 50.0;
        cam.rotation = Mat3::from_diagonal(Vec3::new(1.0, 1.0, 2.0));
        assert!(matches!(
            cam.validate(),
            Err(CameraError::NotARotation { .. })
        ));
    }
}
