//! The LaCT harmonizer network (method.md §4): tokenizer, L blocks of per-view attention +
//! large-chunk TTT + MLP (pre-norm residual, weight-only LayerNorms), and the RGB head.
//!
//! Input: context views (camera + image + static mask; masked pixels are hidden by setting them
//! to black) and query cameras; output: one `[S,S,3]` image per query in (0,1).

use super::config::HarmonizerConfig;
use super::rays::{normalised_poses, view_tokens};
use super::ttt::{TokenWeighting, TttLayer};
use crate::camera::Camera;
use anyhow::{Result, bail};
use burn::module::{Module, Param};
use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::{gelu, sigmoid, softmax};
use burn::tensor::{Device, Tensor, TensorData};

/// Epsilon of the q/k RMSNorms.
const QK_RMS_EPS: f64 = 1e-6;
/// Standard deviation of every linear layer's initial weights (LaCT).
const INIT_STD: f64 = 0.02;

/// One context view.
#[derive(Clone, Debug)]
pub struct ContextView {
    /// Camera at S×S.
    pub camera: Camera,
    /// `[S][S][3]` colour in [0,1].
    pub rgb: Vec<f32>,
    /// `[S][S]` static mask (1 = visible to the model, 0 = hidden).
    pub static_mask: Vec<f32>,
}

/// A harmonizer request: context views and the cameras to render.
#[derive(Clone, Debug)]
pub struct HarmonizerInput {
    /// Context views (the target's own masked image is usually the first).
    pub context: Vec<ContextView>,
    /// Query cameras at S×S.
    pub queries: Vec<Camera>,
}

fn weight_only_norm(dim: usize, device: &Device) -> LayerNorm {
    LayerNormConfig::new(dim).with_bias(false).init(device)
}

fn linear(input: usize, output: usize, std: f64, device: &Device) -> Linear {
    LinearConfig::new(input, output)
        .with_bias(false)
        .with_initializer(Initializer::Normal { mean: 0.0, std })
        .init(device)
}

/// RMS-normalises the last axis of `x` and multiplies by `gain` (broadcast).
fn rms_norm<const D: usize>(x: Tensor<D>, gain: Tensor<D>) -> Tensor<D> {
    let rms = x
        .clone()
        .powi_scalar(2)
        .mean_dim(D - 1)
        .add_scalar(QK_RMS_EPS)
        .sqrt();
    x / rms * gain
}

/// Self-attention restricted to the tokens of one view.
#[derive(Module, Debug)]
pub struct ViewAttention {
    /// `Linear(d, 3d)`.
    pub qkv: Linear,
    /// Per-head RMSNorm gain of q `[head_dim]`.
    pub q_gain: Param<Tensor<1>>,
    /// Per-head RMSNorm gain of k `[head_dim]`.
    pub k_gain: Param<Tensor<1>>,
    /// `Linear(d, d)`.
    pub out_proj: Linear,
    heads: usize,
}

impl ViewAttention {
    /// `x` `[V, T, d]` → `[V, T, d]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [v, t, d] = x.dims();
        let hd = d / self.heads;
        let qkv = self.qkv.forward(x);
        let split = |i: usize| {
            qkv.clone()
                .narrow(2, i * d, d)
                .reshape([v, t, self.heads, hd])
                .swap_dims(1, 2)
        };
        let gain = |g: &Param<Tensor<1>>| g.val().reshape([1, 1, 1, hd]);
        let q = rms_norm(split(0), gain(&self.q_gain));
        let k = rms_norm(split(1), gain(&self.k_gain));
        let values = split(2);
        let scores = q.matmul(k.swap_dims(2, 3)).div_scalar((hd as f64).sqrt());
        let out = softmax(scores, 3)
            .matmul(values)
            .swap_dims(1, 2)
            .reshape([v, t, d]);
        self.out_proj.forward(out)
    }
}

/// `Linear(d, 4d) → GELU → Linear(4d, d)`, no biases.
#[derive(Module, Debug)]
pub struct Mlp {
    /// Up projection.
    pub up: Linear,
    /// Down projection.
    pub down: Linear,
}

/// One block.
#[derive(Module, Debug)]
pub struct Block {
    /// Norm before attention.
    pub attention_norm: LayerNorm,
    /// Per-view attention.
    pub attention: ViewAttention,
    /// Norm before TTT.
    pub ttt_norm: LayerNorm,
    /// Large-chunk TTT over all tokens.
    pub ttt: TttLayer,
    /// Norm before the MLP.
    pub mlp_norm: LayerNorm,
    /// MLP.
    pub mlp: Mlp,
}

impl Block {
    fn forward(
        &self,
        x: Tensor<2>,
        views: usize,
        context: usize,
        weighting: TokenWeighting,
    ) -> Tensor<2> {
        let [n, d] = x.dims();
        let per_view = n / views;
        let a = self
            .attention
            .forward(
                self.attention_norm
                    .forward(x.clone())
                    .reshape([views, per_view, d]),
            )
            .reshape([n, d]);
        let x = x + a;
        let x = x.clone()
            + self
                .ttt
                .forward(self.ttt_norm.forward(x), context, weighting);
        let h = self.mlp_norm.forward(x.clone());
        x + self.mlp.down.forward(gelu(self.mlp.up.forward(h)))
    }
}

/// The harmonizer.
#[derive(Module, Debug)]
pub struct Harmonizer {
    /// `Linear(12p², d)` token embedding.
    pub embed: Linear,
    /// Norm after the embedding.
    pub embed_norm: LayerNorm,
    /// The blocks.
    pub blocks: Vec<Block>,
    /// Norm before the head.
    pub head_norm: LayerNorm,
    /// `Linear(d, 3p²)` RGB head (then sigmoid).
    pub head: Linear,
    image_size: usize,
    patch: usize,
    mask_aware: bool,
}

impl Harmonizer {
    /// A freshly initialised model (LaCT init: linears N(0, 0.02), output projections
    /// N(0, 0.02/√(3L))).
    pub fn new(config: &HarmonizerConfig, device: &Device) -> Result<Self> {
        config.validate().map_err(anyhow::Error::msg)?;
        let d = config.dim;
        let out_std = INIT_STD / ((3 * config.layers) as f64).sqrt();
        let blocks = (0..config.layers)
            .map(|_| Block {
                attention_norm: weight_only_norm(d, device),
                attention: ViewAttention {
                    qkv: linear(d, 3 * d, INIT_STD, device),
                    q_gain: Param::from_tensor(Tensor::ones([config.attention_head_dim], device)),
                    k_gain: Param::from_tensor(Tensor::ones([config.attention_head_dim], device)),
                    out_proj: linear(d, d, out_std, device),
                    heads: config.attention_heads(),
                },
                ttt_norm: weight_only_norm(d, device),
                ttt: TttLayer::new(
                    d,
                    config.ttt_hidden(),
                    config.ttt_base_lr,
                    config.muon_steps,
                    out_std,
                    device,
                ),
                mlp_norm: weight_only_norm(d, device),
                mlp: Mlp {
                    up: linear(d, 4 * d, INIT_STD, device),
                    down: linear(4 * d, d, out_std, device),
                },
            })
            .collect();
        Ok(Self {
            embed: linear(config.raw_token_len(), d, INIT_STD, device),
            embed_norm: weight_only_norm(d, device),
            blocks,
            head_norm: weight_only_norm(d, device),
            head: linear(d, 3 * config.patch * config.patch, INIT_STD, device),
            image_size: config.image_size,
            patch: config.patch,
            mask_aware: config.mask_aware,
        })
    }

    /// Image side S the model runs at.
    pub fn image_size(&self) -> usize {
        self.image_size
    }

    /// Number of parameters.
    pub fn parameter_count(&self) -> usize {
        self.num_params()
    }

    /// Checks `input` against the model's size; errors name the view and field.
    pub fn validate(&self, input: &HarmonizerInput) -> Result<()> {
        let s = self.image_size;
        if input.context.is_empty() {
            bail!("harmonizer input has no context views");
        }
        if input.queries.is_empty() {
            bail!("harmonizer input has no query cameras");
        }
        let cameras = input
            .context
            .iter()
            .map(|c| ("context", &c.camera))
            .chain(input.queries.iter().map(|q| ("query", q)));
        for (i, (kind, camera)) in cameras.enumerate() {
            if camera.width as usize != s || camera.height as usize != s {
                bail!(
                    "harmonizer {kind} camera {i} is {}x{}, the model runs at {s}x{s} (resize views and scale intrinsics first)",
                    camera.width,
                    camera.height
                );
            }
            camera
                .validate()
                .map_err(|e| anyhow::anyhow!("harmonizer {kind} camera {i}: {e}"))?;
        }
        for (i, view) in input.context.iter().enumerate() {
            if view.rgb.len() != s * s * 3 {
                bail!(
                    "harmonizer context view {i}: rgb has {} values, expected {s}·{s}·3",
                    view.rgb.len()
                );
            }
            if view.static_mask.len() != s * s {
                bail!(
                    "harmonizer context view {i}: static_mask has {} values, expected {s}·{s}",
                    view.static_mask.len()
                );
            }
            if view
                .rgb
                .iter()
                .chain(&view.static_mask)
                .any(|v| !v.is_finite())
            {
                bail!("harmonizer context view {i}: rgb or static_mask holds NaN or infinity");
            }
        }
        Ok(())
    }

    /// Renders the query views: `[Q, S, S, 3]` in (0,1). The update is mask-aware when the
    /// config says so; [`Self::forward_with`] chooses explicitly.
    pub fn forward(&self, input: &HarmonizerInput, device: &Device) -> Result<Tensor<4>> {
        let weighting = if self.mask_aware {
            TokenWeighting::MaskAware
        } else {
            TokenWeighting::Plain
        };
        self.forward_with(input, weighting, device)
    }

    /// [`Self::forward`] with an explicit token weighting (the `plain_update` baseline runs the
    /// same weights with [`TokenWeighting::Plain`]).
    pub fn forward_with(
        &self,
        input: &HarmonizerInput,
        weighting: TokenWeighting,
        device: &Device,
    ) -> Result<Tensor<4>> {
        self.validate(input)?;
        let (s, p) = (self.image_size, self.patch);
        let cameras: Vec<&Camera> = input
            .context
            .iter()
            .map(|c| &c.camera)
            .chain(input.queries.iter())
            .collect();
        let poses = normalised_poses(&cameras);
        let mut raw = Vec::new();
        for (i, view) in input.context.iter().enumerate() {
            let hidden: Vec<f32> = view
                .rgb
                .iter()
                .enumerate()
                .map(|(j, &c)| {
                    if view.static_mask[j / 3] >= 0.5 {
                        c
                    } else {
                        0.0
                    }
                })
                .collect();
            raw.extend(view_tokens(&view.camera, poses[i], Some(&hidden), s, p));
        }
        let nc = input.context.len();
        for (j, camera) in input.queries.iter().enumerate() {
            raw.extend(view_tokens(camera, poses[nc + j], None, s, p));
        }
        let views = nc + input.queries.len();
        let per_view = (s / p) * (s / p);
        let token_len = 12 * p * p;
        let tokens =
            Tensor::<2>::from_data(TensorData::new(raw, [views * per_view, token_len]), device);
        let mut x = self.embed_norm.forward(self.embed.forward(tokens));
        let context = nc * per_view;
        for block in &self.blocks {
            x = block.forward(x, views, context, weighting);
        }
        let q = input.queries.len();
        let query_tokens = x.narrow(0, context, q * per_view);
        let patches = sigmoid(self.head.forward(self.head_norm.forward(query_tokens)));
        // [Q·T, p·p·3] → [Q, S/p, S/p, p, p, 3] → [Q, S/p, p, S/p, p, 3] → [Q, S, S, 3].
        let side = s / p;
        Ok(patches
            .reshape([q, side, side, p, p, 3])
            .swap_dims(2, 3)
            .reshape([q, s, s, 3]))
    }
}
