//! A training view on the device: camera, photo, the user's mask and the content hash
//! `--resume` compares.

use crate::camera::Camera;
use burn::tensor::{Device, Tensor};

/// A training view on the device.
#[derive(Clone)]
pub struct TrainView {
    /// View name.
    pub name: String,
    /// Pinhole camera at training resolution.
    pub camera: Camera,
    /// `[H,W,3]` ground truth in [0,1].
    pub image: Tensor<3>,
    /// `[H,W]` in {0, 1}: the pixels the user's own mask lets this view supervise (1 = fit;
    /// [`crate::scene::user_masks`]); `None`: every pixel. Masked methods never un-mask them.
    pub user_mask: Option<Tensor<2>>,
    /// FNV-1a of the image's and the user mask's values (`crate::hash`): what `--resume`
    /// compares so a run never continues on other pixels with the same names and cameras.
    pub content_hash: u64,
}

impl TrainView {
    /// Uploads a host image `[H][W][3]` for `camera`.
    pub fn new(name: &str, camera: Camera, rgb: &[f32], device: &Device) -> Self {
        let (w, h) = (camera.width as usize, camera.height as usize);
        assert_eq!(
            rgb.len(),
            w * h * 3,
            "image of {name} does not match its camera"
        );
        let mut hash = crate::hash::Fnv1a::default();
        hash.write_f32s(rgb);
        Self {
            name: name.to_string(),
            image: crate::gaussians::float_tensor(rgb.to_vec(), [h, w, 3], device),
            camera,
            user_mask: None,
            content_hash: hash.finish(),
        }
    }

    /// A view of an image already on the device (`[H,W,3]` in [0,1]; rendered scenes), read
    /// back once for its [`Self::content_hash`].
    pub fn from_device_image(name: &str, camera: Camera, image: Tensor<3>) -> Self {
        let values = crate::host::to_host(image.clone(), "a view's image")
            .expect("a rendered image reads back");
        let mut hash = crate::hash::Fnv1a::default();
        hash.write_f32s(&values);
        Self {
            name: name.to_string(),
            camera,
            image,
            user_mask: None,
            content_hash: hash.finish(),
        }
    }

    /// This view with the user's mask `[H·W]` (1 = fit, 0 = ignore) uploaded, or without one.
    pub fn with_user_mask(mut self, mask: Option<&[f32]>, device: &Device) -> Self {
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        self.user_mask = mask.map(|m| {
            assert_eq!(
                m.len(),
                w * h,
                "mask of {} does not match its camera",
                self.name
            );
            crate::gaussians::float_tensor(m.to_vec(), [h, w], device)
        });
        if let Some(m) = mask {
            let mut hash = crate::hash::Fnv1a::default();
            hash.write(&self.content_hash.to_le_bytes());
            hash.write_f32s(m);
            self.content_hash = hash.finish();
        }
        self
    }

    /// `mask` (`[H,W]`, or every pixel when `None`) with the user's ignored pixels removed.
    pub fn and_user_mask(&self, mask: Option<Tensor<2>>) -> Option<Tensor<2>> {
        match (mask, &self.user_mask) {
            (Some(m), Some(u)) => Some(m * u.clone()),
            (None, Some(u)) => Some(u.clone()),
            (m, None) => m,
        }
    }

    /// [`Self::and_user_mask`] of a mask that exists.
    pub fn masked_by_user(&self, mask: Tensor<2>) -> Tensor<2> {
        match &self.user_mask {
            Some(u) => mask * u.clone(),
            None => mask,
        }
    }
}
