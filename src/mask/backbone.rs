//! Frozen feature backbones for the mask MLP (docs/method.md §3, offline fallbacks for DINOv2).
//!
//! - [`Backbone::MobileNetV2`]: torchvision's ImageNet MobileNetV2 (`../shared/data/mobilenet_v2`,
//!   safetensors), BatchNorm folded into the convolutions at load, eval mode. Taps are the
//!   outputs of `features.{i}` blocks (stage ends: 3 → 24 ch stride 4, 6 → 32 ch stride 8,
//!   13 → 96 ch stride 16, 17 → 320 ch stride 32).
//! - [`Backbone::RandomCnn`]: the documented fallback when the weights file is absent — a frozen,
//!   seeded, randomly initialised 3-layer CNN (3→32→64→64, 3×3, stride 2, ReLU; docs/method.md §3
//!   fallback 3), stride 8.
//!
//! Both return per-cell features `[C, G, G]`, L2-normalised over channels, for an image resized
//! (ignoring aspect, as the reference code does) to `(stride·G)²`.

use anyhow::{Context, Result, bail};
use burn::tensor::module::{avg_pool2d, conv2d, interpolate};
use burn::tensor::ops::{AvgPoolOptions, ConvOptions, InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor, TensorData};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::path::Path;

/// ImageNet normalisation mean (torchvision).
const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet normalisation standard deviation (torchvision).
const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];
/// BatchNorm epsilon of torchvision's MobileNetV2.
const BN_EPS: f32 = 1e-5;
/// Added to channel norms before normalising features.
const NORM_EPS: f32 = 1e-6;
/// Seed of the random fallback CNN (fixed so features are reproducible across runs).
const RANDOM_CNN_SEED: u64 = 0x5eed_cafe;

/// MobileNetV2 inverted-residual settings (expansion t, output channels c, repeats n, first
/// stride s), torchvision `inverted_residual_setting`.
const INVERTED_RESIDUALS: [(usize, usize, usize, usize); 7] = [
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
];

/// A convolution with BatchNorm folded in: `y = conv(x, weight) + bias`, then ReLU6 or not.
#[derive(Clone, Debug)]
pub struct FoldedConv {
    weight: Tensor<4>,
    bias: Tensor<1>,
    stride: usize,
    padding: usize,
    groups: usize,
    relu6: bool,
}

impl FoldedConv {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = conv2d(
            x,
            self.weight.clone(),
            Some(self.bias.clone()),
            ConvOptions::new(
                [self.stride, self.stride],
                [self.padding, self.padding],
                [1, 1],
                self.groups,
            ),
        );
        if self.relu6 { y.clamp(0.0, 6.0) } else { y }
    }
}

/// One `features.{i}` block of MobileNetV2 (convolutions, residual add when shapes agree).
#[derive(Clone, Debug)]
pub struct Block {
    convs: Vec<FoldedConv>,
    residual: bool,
}

/// A frozen feature extractor (see the module docs).
#[derive(Clone, Debug)]
pub enum Backbone {
    /// ImageNet MobileNetV2 truncated after its deepest tap.
    MobileNetV2 {
        /// `features.0 ..= features.{last tap}`.
        blocks: Vec<Block>,
        /// Block indices whose outputs are concatenated.
        taps: Vec<usize>,
    },
    /// Frozen random 3-layer CNN (stride 8, 64 channels).
    RandomCnn {
        /// The three layers.
        convs: Vec<FoldedConv>,
    },
}

/// Output stride (pixels of the resized input per output cell) of `features.{block}`.
pub fn mobilenet_stride(block: usize) -> usize {
    match block {
        0..=1 => 2,
        2..=3 => 4,
        4..=6 => 8,
        7..=13 => 16,
        _ => 32,
    }
}

/// Output channels of `features.{block}`.
fn mobilenet_channels(block: usize) -> usize {
    match block {
        0 => 32,
        1 => 16,
        2..=3 => 24,
        4..=6 => 32,
        7..=10 => 64,
        11..=13 => 96,
        14..=16 => 160,
        17 => 320,
        _ => 1280,
    }
}

impl Backbone {
    /// Loads MobileNetV2 from a safetensors file (torchvision names) up to the deepest of
    /// `taps` (block indices 0–17). Errors name the file and tensor.
    pub fn mobilenet_v2(path: &Path, taps: &[usize], device: &Device) -> Result<Self> {
        if taps.is_empty() || taps.iter().any(|&t| t > 17) {
            bail!("mask feature taps {taps:?}: need one or more block indices in 0..=17");
        }
        let tensors = crate::weights::read_safetensors(path)
            .with_context(|| format!("loading MobileNetV2 weights from {}", path.display()))?;
        let get = |name: &str| -> Result<(Vec<f32>, Vec<usize>)> {
            let t = tensors
                .get(name)
                .with_context(|| format!("{}: tensor `{name}` is missing", path.display()))?;
            Ok((t.values.clone(), t.shape.clone()))
        };
        let folded = |conv: &str, bn: &str, stride: usize, groups: usize, relu6: bool| {
            let (w, shape) = get(&format!("{conv}.weight"))?;
            let (gamma, _) = get(&format!("{bn}.weight"))?;
            let (beta, _) = get(&format!("{bn}.bias"))?;
            let (mean, _) = get(&format!("{bn}.running_mean"))?;
            let (var, _) = get(&format!("{bn}.running_var"))?;
            if shape.len() != 4 || gamma.len() != shape[0] {
                bail!(
                    "{}: `{conv}.weight` has shape {shape:?}, inconsistent with `{bn}`",
                    path.display()
                );
            }
            for (name, values) in [
                ("bias", &beta),
                ("running_mean", &mean),
                ("running_var", &var),
            ] {
                if values.len() != shape[0] {
                    bail!(
                        "{}: `{bn}.{name}` has {} entries for the {} filters of `{conv}.weight`",
                        path.display(),
                        values.len(),
                        shape[0]
                    );
                }
            }
            if var.iter().any(|v| !v.is_finite() || *v < 0.0) {
                bail!(
                    "{}: `{bn}.running_var` holds a negative or non-finite variance",
                    path.display()
                );
            }
            let per_out = w.len() / shape[0];
            let mut weight = w;
            let mut bias = vec![0.0f32; shape[0]];
            for o in 0..shape[0] {
                let s = gamma[o] / (var[o] + BN_EPS).sqrt();
                weight[o * per_out..(o + 1) * per_out]
                    .iter_mut()
                    .for_each(|v| *v *= s);
                bias[o] = beta[o] - mean[o] * s;
            }
            let kernel = shape[2];
            Ok::<_, anyhow::Error>(FoldedConv {
                weight: Tensor::from_data(
                    TensorData::new(weight, [shape[0], shape[1], shape[2], shape[3]]),
                    device,
                ),
                bias: Tensor::from_data(TensorData::new(bias, [shape[0]]), device),
                stride,
                padding: kernel / 2,
                groups,
                relu6,
            })
        };
        let last = *taps.iter().max().expect("taps is not empty");
        let mut blocks = vec![Block {
            convs: vec![folded("features.0.0", "features.0.1", 2, 1, true)?],
            residual: false,
        }];
        let mut index = 1;
        let mut in_channels = 32;
        'stages: for (t, c, n, s) in INVERTED_RESIDUALS {
            for repeat in 0..n {
                if index > last {
                    break 'stages;
                }
                let stride = if repeat == 0 { s } else { 1 };
                let hidden = in_channels * t;
                let p = format!("features.{index}.conv");
                let convs = if t == 1 {
                    vec![
                        folded(
                            &format!("{p}.0.0"),
                            &format!("{p}.0.1"),
                            stride,
                            hidden,
                            true,
                        )?,
                        folded(&format!("{p}.1"), &format!("{p}.2"), 1, 1, false)?,
                    ]
                } else {
                    vec![
                        folded(&format!("{p}.0.0"), &format!("{p}.0.1"), 1, 1, true)?,
                        folded(
                            &format!("{p}.1.0"),
                            &format!("{p}.1.1"),
                            stride,
                            hidden,
                            true,
                        )?,
                        folded(&format!("{p}.2"), &format!("{p}.3"), 1, 1, false)?,
                    ]
                };
                blocks.push(Block {
                    convs,
                    residual: stride == 1 && in_channels == c,
                });
                in_channels = c;
                index += 1;
            }
        }
        let mut taps = taps.to_vec();
        taps.sort_unstable();
        taps.dedup();
        Ok(Self::MobileNetV2 { blocks, taps })
    }

    /// The random fallback CNN (He-uniform weights from a fixed seed, zero biases).
    pub fn random_cnn(device: &Device) -> Self {
        let mut rng = StdRng::seed_from_u64(RANDOM_CNN_SEED);
        let convs = [(3, 32), (32, 64), (64, 64)]
            .into_iter()
            .map(|(i, o)| {
                let bound = (6.0 / (i * 9) as f32).sqrt();
                let w: Vec<f32> = (0..o * i * 9)
                    .map(|_| rng.random_range(-bound..bound))
                    .collect();
                FoldedConv {
                    weight: Tensor::from_data(TensorData::new(w, [o, i, 3, 3]), device),
                    bias: Tensor::zeros([o], device),
                    stride: 2,
                    padding: 1,
                    groups: 1,
                    // ReLU (clamp at 6 never binds for these magnitudes; same op as MobileNet).
                    relu6: true,
                }
            })
            .collect();
        Self::RandomCnn { convs }
    }

    /// The device the weights live on.
    pub fn device(&self) -> Device {
        match self {
            Self::MobileNetV2 { blocks, .. } => blocks[0].convs[0].weight.device(),
            Self::RandomCnn { convs } => convs[0].weight.device(),
        }
    }

    /// Output stride of the feature grid.
    pub fn stride(&self) -> usize {
        match self {
            Self::MobileNetV2 { taps, .. } => {
                taps.iter().map(|&t| mobilenet_stride(t)).max().unwrap_or(1)
            }
            Self::RandomCnn { .. } => 8,
        }
    }

    /// Feature channels per cell.
    pub fn channels(&self) -> usize {
        match self {
            Self::MobileNetV2 { taps, .. } => taps.iter().map(|&t| mobilenet_channels(t)).sum(),
            Self::RandomCnn { .. } => 64,
        }
    }

    /// Features of `image` (`[H,W,3]` in [0,1]) on a `grid × grid` lattice: `[C, grid, grid]`,
    /// unit length over channels. The image is resized to `(stride·grid)²` first.
    /// The input is moved to the backbone's device when it lives elsewhere; the output stays on
    /// the backbone's device. One image per pass: batching the start-up's 32 views 8 per pass
    /// on Flex took 1.94 s against 1.23 s one by one (docs/history/notebook-2026-12.md#mask-on-flex).
    pub fn features(&self, image: Tensor<3>, grid: usize) -> Tensor<3> {
        let device = self.device();
        let image = super::moved(image, &device);
        let side = self.stride() * grid;
        let x = image.permute([2, 0, 1]).unsqueeze_dim::<4>(0);
        let x = interpolate(
            x,
            InterpolateOptions::new(InterpolateMode::Bilinear)
                .with_align_corners(false)
                .with_output_size([side, side]),
        );
        let features = match self {
            Self::MobileNetV2 { blocks, taps } => {
                let mean = Tensor::<1>::from_floats(IMAGENET_MEAN, &device).reshape([1, 3, 1, 1]);
                let std = Tensor::<1>::from_floats(IMAGENET_STD, &device).reshape([1, 3, 1, 1]);
                let mut x = (x - mean) / std;
                let mut outputs = Vec::new();
                for (i, block) in blocks.iter().enumerate() {
                    let input = x.clone();
                    for conv in &block.convs {
                        x = conv.forward(x);
                    }
                    if block.residual {
                        x = x + input;
                    }
                    if taps.contains(&i) {
                        let factor = self.stride() / mobilenet_stride(i);
                        outputs.push(if factor > 1 {
                            avg_pool2d(
                                x.clone(),
                                AvgPoolOptions::new([factor, factor]).with_stride([factor, factor]),
                            )
                        } else {
                            x.clone()
                        });
                    }
                }
                Tensor::cat(outputs, 1)
            }
            Self::RandomCnn { convs } => {
                let mut x = x.mul_scalar(2.0).sub_scalar(1.0);
                for conv in convs {
                    x = conv.forward(x);
                }
                x
            }
        };
        let features = features.squeeze_dim::<3>(0);
        let norm = features
            .clone()
            .powi_scalar(2)
            .sum_dim(0)
            .sqrt()
            .add_scalar(NORM_EPS);
        features / norm
    }
}
