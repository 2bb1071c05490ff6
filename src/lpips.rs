//! LPIPS v0.1 (Zhang et al. 2018) with the AlexNet or VGG16 trunk, frozen, in burn tensor ops.
//!
//! Pipeline (richzhang/PerceptualSimilarity `lpips.LPIPS(version='0.1')`, reproduced by
//! `../shared/data/lpips/reference_lpips.py`): inputs in [0,1] → x = 2·img − 1 →
//! (x − shift)/scale → the trunk's five ReLU taps → unit-normalise across channels (1e-10 added
//! to the norm) → squared difference → 1×1 linear head (no bias) → spatial mean → sum of layers.
//! Weights: `alex.safetensors` / `vgg16.safetensors` (OIHW convs named `features.{i}`, heads
//! `lin{l}.weight`); nothing is downloaded.

use anyhow::{Context, Result, bail};
use burn::tensor::module::{conv2d, max_pool2d};
use burn::tensor::ops::{ConvOptions, MaxPoolOptions};
use burn::tensor::{Device, Tensor, TensorData};
use std::path::Path;

/// LPIPS input shift (per channel, applied to x ∈ [−1,1]).
const SHIFT: [f32; 3] = [-0.030, -0.088, -0.188];
/// LPIPS input scale.
const SCALE: [f32; 3] = [0.458, 0.448, 0.450];
/// Added to the channel norm before unit-normalising (LPIPS `normalize_tensor`).
const NORM_EPS: f32 = 1e-10;

/// Which trunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LpipsNet {
    /// AlexNet (the evaluation metric).
    Alex,
    /// VGG16 (the harmonizer's perceptual loss).
    Vgg16,
}

/// One trunk layer: a conv (torchvision index, stride, padding, whether its ReLU is a tap) or a
/// max-pool (kernel, stride; no padding, floor mode).
#[derive(Clone, Copy, Debug)]
enum Layer {
    Conv {
        index: usize,
        stride: usize,
        padding: usize,
        tap: bool,
    },
    Pool {
        kernel: usize,
        stride: usize,
    },
}

const fn conv(index: usize, stride: usize, padding: usize, tap: bool) -> Layer {
    Layer::Conv {
        index,
        stride,
        padding,
        tap,
    }
}
const fn pool(kernel: usize, stride: usize) -> Layer {
    Layer::Pool { kernel, stride }
}

/// torchvision `alexnet().features` up to its fifth ReLU.
const ALEX: &[Layer] = &[
    conv(0, 4, 2, true),
    pool(3, 2),
    conv(3, 1, 2, true),
    pool(3, 2),
    conv(6, 1, 1, true),
    conv(8, 1, 1, true),
    conv(10, 1, 1, true),
];

/// torchvision `vgg16().features` up to relu5_3.
const VGG16: &[Layer] = &[
    conv(0, 1, 1, false),
    conv(2, 1, 1, true),
    pool(2, 2),
    conv(5, 1, 1, false),
    conv(7, 1, 1, true),
    pool(2, 2),
    conv(10, 1, 1, false),
    conv(12, 1, 1, false),
    conv(14, 1, 1, true),
    pool(2, 2),
    conv(17, 1, 1, false),
    conv(19, 1, 1, false),
    conv(21, 1, 1, true),
    pool(2, 2),
    conv(24, 1, 1, false),
    conv(26, 1, 1, false),
    conv(28, 1, 1, true),
];

/// A loaded LPIPS network (weights on one device).
pub struct Lpips {
    layers: &'static [Layer],
    /// Conv weights `[O,I,kh,kw]` and biases `[O]`, by torchvision index.
    convs: Vec<(usize, Tensor<4>, Tensor<1>)>,
    /// Linear heads `[1,C,1,1]`, one per tap.
    heads: Vec<Tensor<4>>,
}

impl Lpips {
    /// Loads `net`'s weights from a safetensors file onto `device`; errors name the file and
    /// the missing or misshapen tensor.
    pub fn load(path: &Path, net: LpipsNet, device: &Device) -> Result<Self> {
        let tensors = crate::weights::read_safetensors(path)
            .with_context(|| format!("loading LPIPS weights from {}", path.display()))?;
        let layers = match net {
            LpipsNet::Alex => ALEX,
            LpipsNet::Vgg16 => VGG16,
        };
        let fetch = |name: &str, rank: usize| -> Result<(Vec<f32>, Vec<usize>)> {
            let t = tensors
                .get(name)
                .with_context(|| format!("{}: tensor `{name}` is missing", path.display()))?;
            if t.shape.len() != rank {
                bail!(
                    "{}: tensor `{name}` has shape {:?}, expected rank {rank}",
                    path.display(),
                    t.shape
                );
            }
            Ok((t.values.clone(), t.shape.clone()))
        };
        let mut convs = Vec::new();
        // Channels flowing into the next conv (RGB in) and out of each tap, to check the chain
        // here rather than inside conv2d at the final evaluation.
        let mut channels = 3;
        let mut tap_channels = Vec::new();
        for layer in layers {
            if let Layer::Conv { index, tap, .. } = *layer {
                let (w, ws) = fetch(&format!("features.{index}.weight"), 4)?;
                let (b, bs) = fetch(&format!("features.{index}.bias"), 1)?;
                if bs[0] != ws[0] {
                    bail!(
                        "{}: features.{index}.bias has {} entries for {} filters",
                        path.display(),
                        bs[0],
                        ws[0]
                    );
                }
                if ws[1] != channels || ws[2] != ws[3] || ws[2] == 0 {
                    bail!(
                        "{}: features.{index}.weight has shape {ws:?}, expected [_, {channels}, k, k] \
                         ({channels} channels come out of the layer before it)",
                        path.display()
                    );
                }
                channels = ws[0];
                if tap {
                    tap_channels.push(channels);
                }
                convs.push((
                    index,
                    Tensor::from_data(TensorData::new(w, [ws[0], ws[1], ws[2], ws[3]]), device),
                    Tensor::from_data(TensorData::new(b, [bs[0]]), device),
                ));
            }
        }
        let taps = layers
            .iter()
            .filter(|l| matches!(l, Layer::Conv { tap: true, .. }))
            .count();
        let mut heads = Vec::new();
        for (l, &c) in tap_channels.iter().enumerate().take(taps) {
            let (w, s) = fetch(&format!("lin{l}.weight"), 4)?;
            if s != [1, c, 1, 1] {
                bail!(
                    "{}: lin{l}.weight has shape {s:?}, expected [1, {c}, 1, 1] (tap {l} has {c} channels)",
                    path.display()
                );
            }
            heads.push(Tensor::from_data(
                TensorData::new(w, [s[0], s[1], s[2], s[3]]),
                device,
            ));
        }
        Ok(Self {
            layers,
            convs,
            heads,
        })
    }

    /// The five tap feature maps of `[1,3,H,W]` input already in LPIPS' normalised space.
    fn features(&self, mut x: Tensor<4>) -> Vec<Tensor<4>> {
        let mut taps = Vec::new();
        let mut convs = self.convs.iter();
        for layer in self.layers {
            match *layer {
                Layer::Pool { kernel, stride } => {
                    x = max_pool2d(
                        x,
                        MaxPoolOptions::new([kernel, kernel]).with_stride([stride, stride]),
                    );
                }
                Layer::Conv {
                    stride,
                    padding,
                    tap,
                    ..
                } => {
                    let (_, w, b) = convs.next().expect("one conv weight per conv layer");
                    x = conv2d(
                        x,
                        w.clone(),
                        Some(b.clone()),
                        ConvOptions::new([stride, stride], [padding, padding], [1, 1], 1),
                    )
                    .clamp_min(0.0);
                    if tap {
                        taps.push(x.clone());
                    }
                }
            }
        }
        taps
    }

    /// `[H,W,3]` image in [0,1] → `[1,3,H,W]` network input.
    fn prepare(&self, image: Tensor<3>) -> Tensor<4> {
        let device = image.device();
        let x = crate::metrics::to_nchw(image)
            .mul_scalar(2.0)
            .sub_scalar(1.0);
        let shift = Tensor::<4>::from_data(TensorData::new(SHIFT.to_vec(), [1, 3, 1, 1]), &device);
        let scale = Tensor::<4>::from_data(TensorData::new(SCALE.to_vec(), [1, 3, 1, 1]), &device);
        (x - shift) / scale
    }

    /// Per-layer LPIPS terms `[taps]` as a tensor (differentiable in both images).
    pub fn layer_terms(&self, a: Tensor<3>, b: Tensor<3>) -> Vec<Tensor<1>> {
        let fa = self.features(self.prepare(a));
        let fb = self.features(self.prepare(b));
        let unit = |f: Tensor<4>| {
            let norm = f
                .clone()
                .powi_scalar(2)
                .sum_dim(1)
                .sqrt()
                .add_scalar(NORM_EPS);
            f / norm
        };
        fa.into_iter()
            .zip(fb)
            .zip(&self.heads)
            .map(|((x, y), head)| {
                let diff = (unit(x) - unit(y)).powi_scalar(2);
                conv2d(
                    diff,
                    head.clone(),
                    None,
                    ConvOptions::new([1, 1], [0, 0], [1, 1], 1),
                )
                .mean()
            })
            .collect()
    }

    /// LPIPS distance of two `[H,W,3]` images in [0,1] (one-element tensor, differentiable).
    pub fn distance(&self, a: Tensor<3>, b: Tensor<3>) -> Tensor<1> {
        let terms = self.layer_terms(a, b);
        Tensor::cat(terms, 0).sum()
    }

    /// The device the network's weights are on.
    pub fn device(&self) -> Device {
        self.heads[0].device()
    }

    /// LPIPS distance as a number; `a` and `b` are moved to the network's device
    /// ([`Self::device`]) when they live elsewhere.
    pub fn distance_value(&self, a: Tensor<3>, b: Tensor<3>) -> f64 {
        let device = self.device();
        let here = |t: Tensor<3>| {
            if t.device() == device {
                t
            } else {
                Tensor::from_data(t.into_data(), &device)
            }
        };
        self.distance(here(a), here(b)).into_scalar::<f32>() as f64
    }
}
