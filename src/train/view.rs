//! A training view: camera, photo, the user's mask and the content hash `--resume` compares.
//!
//! The photo lives either on the device as `[H,W,3]` f32 (small captures, rendered views) or on
//! the host as 8-bit RGB, uploaded when a step asks for it through a [`DeviceImageCache`] that
//! keeps the last few: then device memory grows with the batch, not the capture
//! (`data.image_storage`, docs/fitting.md).

use crate::camera::Camera;
use burn::tensor::{Device, Tensor};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

/// Where a view's photo lives.
#[derive(Clone)]
enum Pixels {
    /// `[H,W,3]` f32 in [0,1] on the device.
    Device(Tensor<3>),
    /// `[H·W·3]` 8-bit RGB (value = byte / 255) on the host, uploaded through `cache` under
    /// `key`.
    Host {
        rgb: Arc<[u8]>,
        device: Device,
        cache: DeviceImageCache,
        key: u64,
    },
    /// An 8-bit PNG of exactly the view's values (the image cache's file), decoded and
    /// uploaded through `cache` under `key`.
    Disk {
        file: Arc<std::path::Path>,
        device: Device,
        cache: DeviceImageCache,
        key: u64,
    },
}

/// The device copies of the host-stored views asked for last, at most `capacity` of them (the
/// step's view and the few a stage reads beside it): shared by the views of one capture.
#[derive(Clone)]
pub struct DeviceImageCache {
    state: Arc<Mutex<CacheState>>,
}

struct CacheState {
    capacity: usize,
    next_key: u64,
    /// Most recently used last.
    entries: VecDeque<(u64, Tensor<3>)>,
}

impl DeviceImageCache {
    /// A cache holding at most `capacity` (≥ 1) uploaded views.
    pub fn new(capacity: usize) -> Self {
        Self {
            state: Arc::new(Mutex::new(CacheState {
                capacity: capacity.max(1),
                next_key: 0,
                entries: VecDeque::new(),
            })),
        }
    }

    /// Views uploaded and held now.
    pub fn len(&self) -> usize {
        self.lock().entries.len()
    }

    /// Whether no view is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, CacheState> {
        // A panic while holding the lock leaves only a list of handles: still usable.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn new_key(&self) -> u64 {
        let mut state = self.lock();
        state.next_key += 1;
        state.next_key
    }

    /// The device copy under `key`, made by `upload` when not held (evicting the least
    /// recently used past the capacity).
    fn get(&self, key: u64, upload: impl FnOnce() -> Tensor<3>) -> Tensor<3> {
        let mut state = self.lock();
        if let Some(i) = state.entries.iter().position(|(k, _)| *k == key) {
            let entry = state.entries.remove(i).expect("index in range");
            let image = entry.1.clone();
            state.entries.push_back(entry);
            return image;
        }
        let image = upload();
        state.entries.push_back((key, image.clone()));
        while state.entries.len() > state.capacity {
            state.entries.pop_front();
        }
        image
    }
}

/// A training (or test) view.
#[derive(Clone)]
pub struct TrainView {
    /// View name.
    pub name: String,
    /// Pinhole camera at training resolution.
    pub camera: Camera,
    /// The photo (see [`Self::image`]).
    pixels: Pixels,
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
        let pixels = Pixels::Device(crate::gaussians::float_tensor(
            rgb.to_vec(),
            [h, w, 3],
            device,
        ));
        Self::with_pixels(name, camera, pixels, rgb)
    }

    /// Keeps a host image `[H][W][3]` for `camera` as 8-bit RGB on the host, uploaded through
    /// `cache` when asked for. Photos are 8-bit (`scene::images` quantises what it loads), so
    /// for them this is exact: the same values, the same [`Self::content_hash`] as
    /// [`Self::new`]; other values are rounded to the nearest 1/255.
    pub fn new_on_host(
        name: &str,
        camera: Camera,
        rgb: &[f32],
        cache: &DeviceImageCache,
        device: &Device,
    ) -> Self {
        let (w, h) = (camera.width as usize, camera.height as usize);
        assert_eq!(
            rgb.len(),
            w * h * 3,
            "image of {name} does not match its camera"
        );
        let bytes: Arc<[u8]> = rgb
            .iter()
            .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect();
        let values = dequantize(&bytes);
        let pixels = Pixels::Host {
            rgb: bytes,
            device: device.clone(),
            cache: cache.clone(),
            key: cache.new_key(),
        };
        Self::with_pixels(name, camera, pixels, &values)
    }

    /// A view of `pixels` without a user mask, hashed from `values` (what it holds).
    fn with_pixels(name: &str, camera: Camera, pixels: Pixels, values: &[f32]) -> Self {
        let mut hash = crate::hash::Fnv1a::default();
        hash.write_f32s(values);
        Self {
            name: name.to_string(),
            camera,
            pixels,
            user_mask: None,
            content_hash: hash.finish(),
        }
    }

    /// Keeps only `file`, an 8-bit PNG holding exactly `rgb` (the image cache's), read back
    /// and uploaded through `cache` when asked for; `rgb` gives the content hash.
    pub fn new_on_disk(
        name: &str,
        camera: Camera,
        rgb: &[f32],
        file: &std::path::Path,
        cache: &DeviceImageCache,
        device: &Device,
    ) -> Self {
        let pixels = Pixels::Disk {
            file: file.into(),
            device: device.clone(),
            cache: cache.clone(),
            key: cache.new_key(),
        };
        Self::with_pixels(name, camera, pixels, rgb)
    }

    /// `[H,W,3]` ground truth in [0,1] on the device: the stored tensor, or the host photo's
    /// (or cache file's) upload, held by the cache for the next few asks.
    ///
    /// Panics, naming the file, when a disk-stored view's cache file was removed or damaged
    /// while the fit ran.
    pub fn image(&self) -> Tensor<3> {
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        match &self.pixels {
            Pixels::Device(image) => image.clone(),
            Pixels::Host {
                rgb,
                device,
                cache,
                key,
            } => cache.get(*key, || {
                crate::gaussians::float_tensor(dequantize(rgb), [h, w, 3], device)
            }),
            Pixels::Disk {
                file,
                device,
                cache,
                key,
            } => cache.get(*key, || {
                let rgb = match crate::scene::images::read_rgb(file) {
                    Ok((rgb, fw, fh)) if (fw as usize, fh as usize) == (w, h) => rgb,
                    Ok((_, fw, fh)) => panic!(
                        "{}: the cached image of {} is {fw}x{fh}, its camera {w}x{h} \
                         (data.image_storage = \"disk\" needs the image cache left alone \
                         while the fit runs)",
                        file.display(),
                        self.name
                    ),
                    Err(e) => panic!(
                        "{e} (data.image_storage = \"disk\" reads {}'s photo from the image \
                         cache each step: leave the cache alone while the fit runs)",
                        self.name
                    ),
                };
                crate::gaussians::float_tensor(rgb, [h, w, 3], device)
            }),
        }
    }

    /// The device the view's image is used on.
    pub fn device(&self) -> Device {
        match &self.pixels {
            Pixels::Device(image) => image.device(),
            Pixels::Host { device, .. } | Pixels::Disk { device, .. } => device.clone(),
        }
    }

    /// Whether the photo is kept off the device (see [`Self::new_on_host`],
    /// [`Self::new_on_disk`]).
    pub fn on_host(&self) -> bool {
        !matches!(self.pixels, Pixels::Device(_))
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
            pixels: Pixels::Device(image),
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

/// 8-bit RGB as [0,1] floats (`byte / 255`, the bits `scene::images` produces).
fn dequantize(bytes: &[u8]) -> Vec<f32> {
    bytes.iter().map(|&b| b as f32 / 255.0).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera(w: u32, h: u32) -> Camera {
        crate::synthetic::look_at(glam::Vec3::Z, glam::Vec3::ZERO, w, h, w as f32)
    }

    #[test]
    fn a_host_view_is_the_device_view_of_an_8_bit_photo_and_the_cache_stays_bounded() {
        let device = crate::device::cpu_device();
        let (w, h) = (5u32, 3u32);
        let photo: Vec<f32> = (0..w * h * 3)
            .map(|i| ((i * 37) % 256) as f32 / 255.0)
            .collect();
        let on_device = TrainView::new("a", camera(w, h), &photo, &device);
        let cache = DeviceImageCache::new(2);
        let views: Vec<TrainView> = (0..4)
            .map(|i| {
                TrainView::new_on_host(&format!("v{i}"), camera(w, h), &photo, &cache, &device)
            })
            .collect();
        assert!(views[0].on_host() && !on_device.on_host());
        assert_eq!(views[0].content_hash, on_device.content_hash);
        let want = on_device.image().into_data();
        for v in &views {
            assert_eq!(v.image().into_data(), want, "{}", v.name);
            assert!(cache.len() <= 2);
        }
        assert_eq!(cache.len(), 2);
        // A value between two bytes rounds to the nearer.
        let mut off = photo.clone();
        off[0] = 0.3;
        let rounded = TrainView::new_on_host("r", camera(w, h), &off, &cache, &device);
        let first = rounded
            .image()
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap()[0];
        assert_eq!(first, 77.0 / 255.0);
    }
}
