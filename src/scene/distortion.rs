//! Brown–Conrady lens distortion (radial k1, k2; tangential p1, p2) and image undistortion.
//!
//! Images are undistorted once at load time into a pinhole image with the *same* intrinsics and
//! size (COLMAP `image_undistorter`'s convention without cropping), so the rasterizer only ever
//! sees pinhole cameras. Pixels whose source falls outside the photo take the nearest edge pixel.

/// Distortion coefficients in OpenCV order. All zero means a pinhole camera.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Distortion {
    /// First radial coefficient.
    pub k1: f32,
    /// Second radial coefficient.
    pub k2: f32,
    /// First tangential coefficient.
    pub p1: f32,
    /// Second tangential coefficient.
    pub p2: f32,
}

impl Distortion {
    /// True when every coefficient is zero (nothing to undistort).
    pub fn is_identity(&self) -> bool {
        *self == Self::default()
    }

    /// True when every coefficient is finite.
    pub fn is_finite(&self) -> bool {
        [self.k1, self.k2, self.p1, self.p2]
            .iter()
            .all(|v| v.is_finite())
    }

    /// Maps undistorted normalised image coordinates `(x, y)` (pixel − c) / f to distorted ones.
    pub fn distort(&self, x: f32, y: f32) -> (f32, f32) {
        let r2 = x * x + y * y;
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        (xd, yd)
    }
}

/// Offset of a pixel's centre from its corner (COLMAP / gsplat: the top-left pixel's centre is
/// at (0.5, 0.5)).
pub const PIXEL_CENTRE: f32 = 0.5;

/// Pinhole intrinsics in pixels: `[fx, fy, cx, cy]`.
pub type Intrinsics = [f32; 4];

/// Undistorts an interleaved RGB f32 image `[height][width][3]` taken with `intrinsics` and
/// `distortion` into the pinhole image of the same size and intrinsics (bilinear resampling).
pub fn undistort_rgb(
    rgb: &[f32],
    width: usize,
    height: usize,
    intrinsics: Intrinsics,
    distortion: &Distortion,
) -> Vec<f32> {
    if distortion.is_identity() {
        return rgb.to_vec();
    }
    let [fx, fy, cx, cy] = intrinsics;
    let mut out = vec![0.0f32; rgb.len()];
    for v in 0..height {
        for u in 0..width {
            // Pixel u covers [u, u+1) with its centre at u + 0.5 (COLMAP's and the
            // rasterizer's convention); array sample positions are centre − 0.5.
            let x = (u as f32 + PIXEL_CENTRE - cx) / fx;
            let y = (v as f32 + PIXEL_CENTRE - cy) / fy;
            let (xd, yd) = distortion.distort(x, y);
            let su = xd * fx + cx - PIXEL_CENTRE;
            let sv = yd * fy + cy - PIXEL_CENTRE;
            let px = bilinear(rgb, width, height, su, sv);
            out[(v * width + u) * 3..(v * width + u) * 3 + 3].copy_from_slice(&px);
        }
    }
    out
}

/// Bilinear sample of an RGB image at continuous pixel coordinates, clamped to the edges.
fn bilinear(rgb: &[f32], width: usize, height: usize, u: f32, v: f32) -> [f32; 3] {
    let u = u.clamp(0.0, (width - 1) as f32);
    let v = v.clamp(0.0, (height - 1) as f32);
    let (u0, v0) = (u.floor() as usize, v.floor() as usize);
    let (u1, v1) = ((u0 + 1).min(width - 1), (v0 + 1).min(height - 1));
    let (fu, fv) = (u - u0 as f32, v - v0 as f32);
    let at = |uu: usize, vv: usize, c: usize| rgb[(vv * width + uu) * 3 + c];
    std::array::from_fn(|c| {
        let top = at(u0, v0, c) * (1.0 - fu) + at(u1, v0, c) * fu;
        let bottom = at(u0, v1, c) * (1.0 - fu) + at(u1, v1, c) * fu;
        top * (1.0 - fv) + bottom * fv
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_distortion_keeps_the_image() {
        let rgb: Vec<f32> = (0..4 * 3 * 3).map(|i| i as f32 / 36.0).collect();
        let out = undistort_rgb(&rgb, 4, 3, [2.0, 2.0, 2.0, 1.5], &Distortion::default());
        assert_eq!(out, rgb);
    }

    #[test]
    fn undistortion_moves_a_dot_to_its_pinhole_position() {
        // A bright dot drawn where the distorted camera sees the point at normalised (0.3, 0.2)
        // must appear, after undistortion, at the pinhole projection of that point.
        let (w, h) = (64usize, 48usize);
        let k = [40.0, 40.0, 32.0, 24.0];
        let d = Distortion {
            k1: 0.2,
            k2: -0.05,
            p1: 0.01,
            p2: -0.005,
        };
        let (xd, yd) = d.distort(0.3, 0.2);
        let (su, sv) = (xd * k[0] + k[2] - 0.5, yd * k[1] + k[3] - 0.5);
        let mut rgb = vec![0.0f32; w * h * 3];
        for v in 0..h {
            for u in 0..w {
                let r2 = (u as f32 - su).powi(2) + (v as f32 - sv).powi(2);
                rgb[(v * w + u) * 3] = (-r2 / 2.0).exp();
            }
        }
        let out = undistort_rgb(&rgb, w, h, k, &d);
        let (mut best, mut best_uv) = (0.0, (0, 0));
        for v in 0..h {
            for u in 0..w {
                if out[(v * w + u) * 3] > best {
                    best = out[(v * w + u) * 3];
                    best_uv = (u, v);
                }
            }
        }
        let expected = (0.3 * 40.0 + 32.0 - 0.5, 0.2 * 40.0 + 24.0 - 0.5);
        assert!((best_uv.0 as f32 - expected.0).abs() <= 1.0, "{best_uv:?}");
        assert!((best_uv.1 as f32 - expected.1).abs() <= 1.0, "{best_uv:?}");
    }
}
