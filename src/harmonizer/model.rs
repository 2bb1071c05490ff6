//! The LaCT harmonizer network (docs/method.md §4): tokenizer, L blocks of per-view attention +
//! large-chunk TTT + MLP (pre-norm residual, weight-only LayerNorms), and the RGB head.
//!
//! Input: context views (camera + image + static mask; masked pixels are hidden by setting them
//! to black) and query cameras; output: one `[S,S,3]` image per query in (0,1).

use super::config::{
    GEOMETRY_CHANNELS, GeometryContext, HarmonizerConfig, MIXING_BASE_CANDIDATES,
    MIXING_CHANNELS_BASE, MIXING_CHANNELS_PER_SUPPORT, geometry_token_channels,
    mixing_candidate_count,
};
use super::rays::{
    RAY_CHANNELS, normalised_poses, patch_means, patchify, ray_channels, view_tokens,
};
use super::ttt::{TokenWeighting, TttLayer};
use super::warp::{GeometryView, Prior, Warp, geometric_prior, warp_support};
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
        token_prior: Option<Tensor<2>>,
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
                .forward(self.ttt_norm.forward(x), context, weighting, token_prior);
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
    /// `Linear(d, (3 + C)p²)` head: RGB then sigmoid (pure LaCT), or, with geometry, an RGB
    /// residual over the geometric prior and C mixing coefficients per pixel (C = 0 without
    /// the mixing head); zero-initialised so that the untrained model returns the prior.
    pub head: Linear,
    image_size: usize,
    patch: usize,
    mask_aware: bool,
    geometry: bool,
    /// [`GeometryContext::Warps`] (one token view per warp) when true, else the aggregate.
    warp_views: bool,
    coverage_weights: bool,
    /// Supports the mixing head weighs (0: residual head alone).
    mixing_supports: usize,
}

/// The evidence the fitted scene gives one target, all at the model's S×S grid: what the
/// geometry-conditioned harmonizer reads. Built by [`GeometryInput::build`] from the target's
/// render and depth and the supports' photos, masks and rendered depths.
#[derive(Clone, Debug)]
pub struct GeometryInput {
    /// Target camera.
    pub target_camera: Camera,
    /// Support cameras (for the joint pose normalisation).
    pub support_cameras: Vec<Camera>,
    /// `[S][S][3]` target photo with its hidden pixels zeroed.
    pub target_rgb: Vec<f32>,
    /// `[S][S]` target static mask (1 = visible, 0 = to be filled).
    pub target_static: Vec<f32>,
    /// `[S][S][3]` the target's render from the fitted scene.
    pub render_rgb: Vec<f32>,
    /// Supports warped into the target grid (descending support score).
    pub warps: Vec<Warp>,
    /// `[S][S][3]` the render times its appearance gain onto the target's visible pixels.
    pub corrected_render: Vec<f32>,
    /// `[S][S][3]` per warp: the warp times its appearance gain (same order as `warps`).
    pub corrected_warps: Vec<Vec<f32>>,
    /// `[S][S][3]` the corrected render plus the target's error around the hole spread into it
    /// ([`super::fill::local_correction`]): a candidate of the mixing head.
    pub locally_corrected_render: Vec<f32>,
    /// The geometric prior: mean of the valid corrected warps, corrected render elsewhere.
    pub prior: Prior,
}

impl GeometryInput {
    /// Warps every support into `target` (its rendered depth; `target.rgb` is the photo,
    /// `target.static_mask` says which of its pixels are visible) and builds the prior over
    /// `render_rgb`. Errors name the view and field of a bad buffer.
    pub fn build(
        target: &GeometryView,
        render_rgb: &[f32],
        supports: &[GeometryView],
    ) -> Result<Self> {
        target.validate()?;
        let n = target.camera.num_pixels();
        if render_rgb.len() != 3 * n {
            bail!(
                "view {}: render has {} values, its camera needs {}",
                target.name,
                render_rgb.len(),
                3 * n
            );
        }
        if render_rgb.iter().any(|v| !v.is_finite()) {
            bail!("view {}: render holds NaN or infinity", target.name);
        }
        let warps = supports
            .iter()
            .map(|s| warp_support(target, s))
            .collect::<Result<Vec<_>>>()?;
        let target_rgb: Vec<f32> = target
            .rgb
            .iter()
            .enumerate()
            .map(|(i, &c)| {
                if target.static_mask[i / 3] >= 0.5 {
                    c
                } else {
                    0.0
                }
            })
            .collect();
        Ok(Self::from_warps(
            target.camera.clone(),
            supports.iter().map(|s| s.camera.clone()).collect(),
            target_rgb,
            target.static_mask.to_vec(),
            render_rgb.to_vec(),
            warps,
        ))
    }

    /// A geometry input at `size`² with `supports` warps, for timing the forward pass (its cost
    /// does not depend on the values): a camera 3 units from the origin, textured pseudo-random
    /// evidence, the target's left third hidden, each warp about 80 % valid.
    pub fn timing_probe(size: usize, supports: usize) -> Self {
        let n = size * size;
        let noise = crate::synthetic::noise;
        let camera = crate::synthetic::look_at(
            glam::Vec3::new(0.0, 0.0, -3.0),
            glam::Vec3::ZERO,
            size as u32,
            size as u32,
            size as f32,
        );
        let visible: Vec<f32> = (0..n)
            .map(|p| ((p % size) * 3 >= size) as u8 as f32)
            .collect();
        let target: Vec<f32> = noise(3 * n, 1)
            .iter()
            .enumerate()
            .map(|(i, v)| v * visible[i / 3])
            .collect();
        let warps = (0..supports)
            .map(|k| Warp {
                rgb: noise(3 * n, 10 + k as u64),
                valid: noise(n, 20 + k as u64)
                    .iter()
                    .map(|v| (*v > 0.2) as u8 as f32)
                    .collect(),
            })
            .collect();
        Self::from_warps(
            camera.clone(),
            vec![camera; supports],
            target,
            visible,
            noise(3 * n, 2),
            warps,
        )
    }

    /// The input from its raw evidence (sizes checked by the caller): the appearance-corrected
    /// evidence — each warp and the render times the gain that maps it onto the target's
    /// visible pixels (the supports' and the fit's exposure and white balance differ from the
    /// target's) — the locally corrected render, and the prior over the corrected evidence.
    pub fn from_warps(
        target_camera: Camera,
        support_cameras: Vec<Camera>,
        target_rgb: Vec<f32>,
        target_static: Vec<f32>,
        render_rgb: Vec<f32>,
        warps: Vec<Warp>,
    ) -> Self {
        use super::warp::{appearance_gain, apply_gain};
        let corrected_render = apply_gain(
            &render_rgb,
            appearance_gain(&target_rgb, &target_static, &render_rgb, None),
        );
        let corrected_warps: Vec<Vec<f32>> = warps
            .iter()
            .map(|w| {
                apply_gain(
                    &w.rgb,
                    appearance_gain(&target_rgb, &target_static, &w.rgb, Some(&w.valid)),
                )
            })
            .collect();
        let corrected: Vec<Warp> = corrected_warps
            .iter()
            .zip(&warps)
            .map(|(rgb, w)| Warp {
                rgb: rgb.clone(),
                valid: w.valid.clone(),
            })
            .collect();
        let prior = geometric_prior(&corrected_render, &corrected);
        let (width, height) = (target_camera.width as usize, target_camera.height as usize);
        let locally_corrected_render = super::fill::local_correction(
            &target_rgb,
            &target_static,
            &corrected_render,
            width,
            height,
        );
        Self {
            target_camera,
            support_cameras,
            target_rgb,
            target_static,
            render_rgb,
            warps,
            corrected_render,
            corrected_warps,
            locally_corrected_render,
            prior,
        }
    }

    /// The prior with the target's real pixels outside the mask: the `warp_prior` baseline.
    pub fn prior_composited(&self) -> Vec<f32> {
        super::warp::composite(&self.target_rgb, &self.target_static, &self.prior.rgb)
    }

    /// The prior without appearance correction (mean of the raw valid warps, raw render
    /// elsewhere) with the real pixels outside the mask: the `uncorrected_prior` baseline,
    /// for information (what the prior would be without the per-view exposure correction).
    pub fn uncorrected_prior_composited(&self) -> Vec<f32> {
        let prior = geometric_prior(&self.render_rgb, &self.warps);
        super::warp::composite(&self.target_rgb, &self.target_static, &prior.rgb)
    }

    /// The render with the target's real pixels outside the mask: the `render` baseline.
    pub fn render_composited(&self) -> Vec<f32> {
        super::warp::composite(&self.target_rgb, &self.target_static, &self.render_rgb)
    }

    /// The locally corrected render with the real pixels outside the mask: the `local_render`
    /// baseline (the best hand-made candidate on the fox fits, docs/harmonizer.md).
    pub fn local_render_composited(&self) -> Vec<f32> {
        super::warp::composite(
            &self.target_rgb,
            &self.target_static,
            &self.locally_corrected_render,
        )
    }

    /// Mean of every candidate (corrected render and valid corrected warps) per pixel, with the
    /// real pixels outside the mask: the `candidate_mean` baseline.
    pub fn candidate_mean_composited(&self) -> Vec<f32> {
        let n = self.target_static.len();
        let mut mean = self.corrected_render.clone();
        for p in 0..n {
            let valid: Vec<&Vec<f32>> = self
                .corrected_warps
                .iter()
                .zip(&self.warps)
                .filter(|(_, w)| w.valid[p] > 0.5)
                .map(|(c, _)| c)
                .collect();
            let k = 1.0 + valid.len() as f32;
            for c in 0..3 {
                mean[p * 3 + c] = (self.corrected_render[p * 3 + c]
                    + valid.iter().map(|w| w[p * 3 + c]).sum::<f32>())
                    / k;
            }
        }
        super::warp::composite(&self.target_rgb, &self.target_static, &mean)
    }

    /// `[S][S]` 1 where a fill of this input can be trusted: every visible pixel, and each hidden
    /// pixel with at least `min_agreeing` pieces of evidence — the corrected render where the
    /// render's opacity `render_alpha` `[S][S]` is ≥ `min_alpha`, and every valid corrected
    /// warp — whose spread (RMS over channels of their standard deviation) is ≤ `max_spread`.
    /// Where the fitted scene is immature (floaters and holes behind the masks, warps through
    /// wrong depths), its pieces of evidence disagree, and a fill there is worse than leaving
    /// the pixel out of the loss (docs/history/notebook-2026-12.md#what-limits-prisplat).
    pub fn confident_pixels(
        &self,
        render_alpha: &[f32],
        min_alpha: f32,
        min_agreeing: usize,
        max_spread: f32,
    ) -> Vec<f32> {
        (0..self.target_static.len())
            .map(|p| {
                if self.target_static[p] >= 0.5 {
                    return 1.0;
                }
                let mut evidence: Vec<&[f32]> = self
                    .warps
                    .iter()
                    .zip(&self.corrected_warps)
                    .filter(|(w, _)| w.valid[p] > 0.5)
                    .map(|(_, c)| &c[p * 3..p * 3 + 3])
                    .collect();
                if render_alpha[p] >= min_alpha {
                    evidence.push(&self.corrected_render[p * 3..p * 3 + 3]);
                }
                if evidence.len() < min_agreeing.max(1) {
                    return 0.0;
                }
                let k = evidence.len() as f32;
                let variance: f32 = (0..3)
                    .map(|c| {
                        let mean = evidence.iter().map(|e| e[c]).sum::<f32>() / k;
                        evidence.iter().map(|e| (e[c] - mean).powi(2)).sum::<f32>() / k
                    })
                    .sum::<f32>()
                    / 3.0;
                (variance.sqrt() <= max_spread) as u8 as f32
            })
            .collect()
    }

    /// The mixing head's candidates `[S][S][C][3]`, each minus the prior: the corrected render,
    /// the locally corrected render, then the first `supports` corrected warps where valid
    /// (0 — the prior itself — where invalid or missing).
    pub fn mixing_offsets(&self, supports: usize) -> Vec<f32> {
        let n = self.target_static.len();
        let c = MIXING_BASE_CANDIDATES + supports;
        let mut out = vec![0.0f32; n * c * 3];
        for p in 0..n {
            for k in 0..3 {
                let prior = self.prior.rgb[p * 3 + k];
                let at = |j: usize| (p * c + j) * 3 + k;
                out[at(0)] = self.corrected_render[p * 3 + k] - prior;
                out[at(1)] = self.locally_corrected_render[p * 3 + k] - prior;
                for j in 0..supports.min(self.warps.len()) {
                    if self.warps[j].valid[p] > 0.5 {
                        out[at(MIXING_BASE_CANDIDATES + j)] =
                            self.corrected_warps[j][p * 3 + k] - prior;
                    }
                }
            }
        }
        out
    }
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
            head: linear(
                d,
                config.head_outputs_per_pixel() * config.patch * config.patch,
                // Zero head: the residual starts at 0, the untrained model equals the prior.
                if config.geometry { 0.0 } else { INIT_STD },
                device,
            ),
            image_size: config.image_size,
            patch: config.patch,
            mask_aware: config.mask_aware,
            geometry: config.geometry,
            warp_views: config.geometry_context == GeometryContext::Warps,
            coverage_weights: config.coverage_weights,
            mixing_supports: if config.geometry {
                config.mixing_supports
            } else {
                0
            },
        })
    }

    /// Whether this is the geometry-conditioned harmonizer (else the pure LaCT).
    pub fn is_geometry(&self) -> bool {
        self.geometry
    }

    /// The token weighting the config asks for.
    fn configured_weighting(&self) -> TokenWeighting {
        if self.mask_aware {
            TokenWeighting::MaskAware
        } else {
            TokenWeighting::Plain
        }
    }

    /// Fills the target's hidden pixels from the fitted scene's evidence: `[S, S, 3]` in [0,1],
    /// the real pixels outside the mask, `clamp(prior + residual)` inside. Geometry models only.
    pub fn forward_geometry(&self, input: &GeometryInput, device: &Device) -> Result<Tensor<3>> {
        self.forward_geometry_with(input, self.configured_weighting(), device)
    }

    /// [`Self::forward_geometry`] with the plain update: β ≡ 1 and no coverage weights (the
    /// `plain_update` baseline of ablation f).
    pub fn forward_geometry_plain(
        &self,
        input: &GeometryInput,
        device: &Device,
    ) -> Result<Tensor<3>> {
        self.forward_geometry_inner(input, TokenWeighting::Plain, false, device)
    }

    /// [`Self::forward_geometry`] with an explicit token weighting (coverage weights as the
    /// config says).
    pub fn forward_geometry_with(
        &self,
        input: &GeometryInput,
        weighting: TokenWeighting,
        device: &Device,
    ) -> Result<Tensor<3>> {
        self.forward_geometry_inner(input, weighting, self.coverage_weights, device)
    }

    fn forward_geometry_inner(
        &self,
        input: &GeometryInput,
        weighting: TokenWeighting,
        coverage_weights: bool,
        device: &Device,
    ) -> Result<Tensor<3>> {
        if !self.geometry {
            bail!(
                "this harmonizer is a pure LaCT (geometry = false): it takes posed images, not geometry"
            );
        }
        let (s, p) = (self.image_size, self.patch);
        if input.target_camera.width as usize != s || input.target_camera.height as usize != s {
            bail!(
                "harmonizer target camera is {}x{}, the model runs at {s}x{s}",
                input.target_camera.width,
                input.target_camera.height
            );
        }
        let n = s * s;
        let maps = [
            ("target_rgb", input.target_rgb.len(), 3 * n),
            ("target_static", input.target_static.len(), n),
            ("render_rgb", input.render_rgb.len(), 3 * n),
            ("prior.rgb", input.prior.rgb.len(), 3 * n),
            ("corrected_render", input.corrected_render.len(), 3 * n),
            (
                "locally_corrected_render",
                input.locally_corrected_render.len(),
                3 * n,
            ),
            (
                "corrected_warps (count)",
                input.corrected_warps.len(),
                input.warps.len(),
            ),
        ];
        for (field, got, expected) in maps {
            if got != expected {
                bail!("harmonizer geometry input: {field} has {got} values, expected {expected}");
            }
        }
        for (i, w) in input.warps.iter().enumerate() {
            if w.rgb.len() != 3 * n || w.valid.len() != n || input.corrected_warps[i].len() != 3 * n
            {
                bail!("harmonizer geometry input: warp {i} is not {s}x{s}");
            }
        }
        let (raw, coverage, views) = self.geometry_tokens(input);
        let per_view = (s / p) * (s / p);
        let channels = self.geometry_token_channels();
        let tokens = Tensor::<2>::from_data(
            TensorData::new(raw, [views * per_view, channels * p * p]),
            device,
        );
        let prior_weights = coverage_weights.then(|| {
            Tensor::<2>::from_data(TensorData::new(coverage, [views * per_view, 1]), device)
        });
        let mut x = self.embed_norm.forward(self.embed.forward(tokens));
        for block in &self.blocks {
            x = block.forward(x, views, views * per_view, weighting, prior_weights.clone());
        }
        let target_tokens = x.narrow(0, 0, per_view);
        let candidates = self.mixing_candidates();
        let outputs = 3 + candidates;
        let head = self.head.forward(self.head_norm.forward(target_tokens));
        let side = s / p;
        let head = head
            .reshape([side, side, p, p, outputs])
            .swap_dims(1, 2)
            .reshape([s, s, outputs]);
        let image =
            |v: &[f32]| Tensor::<3>::from_data(TensorData::new(v.to_vec(), [s, s, 3]), device);
        let mut filled = image(&input.prior.rgb) + head.clone().narrow(2, 0, 3);
        if candidates > 0 {
            // prior + Σ_c a_c (candidate_c − prior): per-pixel coefficients over the offsets.
            let offsets = Tensor::<4>::from_data(
                TensorData::new(
                    input.mixing_offsets(self.mixing_supports),
                    [s, s, candidates, 3],
                ),
                device,
            );
            let coefficients = head.narrow(2, 3, candidates).unsqueeze_dim::<4>(3);
            filled = filled + (offsets * coefficients).sum_dim(2).squeeze_dim::<3>(2);
        }
        let filled = filled.clamp(0.0, 1.0);
        let visible = Tensor::<3>::from_data(
            TensorData::new(
                input
                    .target_static
                    .iter()
                    .map(|&m| if m >= 0.5 { 1.0f32 } else { 0.0 })
                    .collect(),
                [s, s, 1],
            ),
            device,
        );
        Ok(image(&input.target_rgb) * visible.clone() + filled * visible.neg().add_scalar(1.0))
    }

    /// Raw geometry tokens `[V·T][21·p²]` (target view first, then one view per warp with
    /// [`GeometryContext::Warps`]), each token's coverage `[V·T]` and the view count V.
    fn geometry_tokens(&self, input: &GeometryInput) -> (Vec<f32>, Vec<f32>, usize) {
        let (s, p) = (self.image_size, self.patch);
        let n = s * s;
        let channels = self.geometry_token_channels();
        let cameras: Vec<&Camera> = std::iter::once(&input.target_camera)
            .chain(input.support_cameras.iter())
            .collect();
        let pose = normalised_poses(&cameras)[0];
        let rays = ray_channels(&input.target_camera, pose, s);
        let visible: Vec<f32> = input
            .target_static
            .iter()
            .map(|&m| if m >= 0.5 { 1.0 } else { 0.0 })
            .collect();
        // One view's per-pixel channels from its evidence (colour, validity, spread) and the
        // same evidence after its appearance gain.
        // The target's evidence (the prior) is defined everywhere (render fallback); a warp's
        // only where it is valid.
        let view_pixels = |evidence: &[f32],
                           validity: &[f32],
                           spread: &[f32],
                           corrected: &[f32],
                           defined_everywhere: bool|
         -> Vec<f32> {
            let mut out = vec![0.0f32; n * channels];
            for px in 0..n {
                let at = px * channels;
                let c = &mut out[at..at + channels];
                c[..RAY_CHANNELS].copy_from_slice(&rays[px]);
                let has = defined_everywhere || validity[px] > 0.0;
                for k in 0..3 {
                    c[9 + k] = if has {
                        2.0 * evidence[px * 3 + k] - 1.0
                    } else {
                        0.0
                    };
                    c[13 + k] = visible[px] * (2.0 * input.target_rgb[px * 3 + k] - 1.0);
                    c[17 + k] = 2.0 * input.render_rgb[px * 3 + k] - 1.0;
                    c[21 + k] = if has {
                        2.0 * corrected[px * 3 + k] - 1.0
                    } else {
                        0.0
                    };
                }
                c[12] = validity[px];
                c[16] = visible[px];
                c[20] = spread[px];
            }
            out
        };
        let mut target_pixels = view_pixels(
            &input.prior.rgb,
            &input.prior.coverage,
            &input.prior.spread,
            &input.corrected_render,
            true,
        );
        if self.mixing_supports > 0 {
            // The mixing head's candidates, on the target's tokens only.
            for px in 0..n {
                let c = &mut target_pixels[px * channels + GEOMETRY_CHANNELS..(px + 1) * channels];
                let local = &input.locally_corrected_render[px * 3..px * 3 + 3];
                for (channel, value) in c.iter_mut().zip(local) {
                    *channel = 2.0 * value - 1.0;
                }
                for j in 0..self.mixing_supports.min(input.warps.len()) {
                    let at = MIXING_CHANNELS_BASE + j * MIXING_CHANNELS_PER_SUPPORT;
                    let valid = input.warps[j].valid[px];
                    for k in 0..3 {
                        c[at + k] = valid * (2.0 * input.corrected_warps[j][px * 3 + k] - 1.0);
                    }
                    c[at + 3] = valid;
                }
            }
        }
        let mut raw = patchify(&target_pixels, s, p, channels);
        let mut coverage = patch_means(&visible, s, p);
        let mut views = 1;
        if self.warp_views {
            for (k, warp) in input.warps.iter().enumerate() {
                let spread: Vec<f32> = (0..n)
                    .map(|px| {
                        warp.valid[px]
                            * (0..3)
                                .map(|k| (warp.rgb[px * 3 + k] - input.prior.rgb[px * 3 + k]).abs())
                                .sum::<f32>()
                            / 3.0
                    })
                    .collect();
                raw.extend(patchify(
                    &view_pixels(
                        &warp.rgb,
                        &warp.valid,
                        &spread,
                        &input.corrected_warps[k],
                        false,
                    ),
                    s,
                    p,
                    channels,
                ));
                let taught: Vec<f32> = (0..n).map(|px| warp.valid[px] * visible[px]).collect();
                coverage.extend(patch_means(&taught, s, p));
                views += 1;
            }
        }
        (raw, coverage, views)
    }

    /// Per-pixel channels of a geometry token (the mixing head's candidates included).
    fn geometry_token_channels(&self) -> usize {
        geometry_token_channels(self.mixing_supports)
    }

    /// Candidate fills the mixing head weighs (0 without it).
    fn mixing_candidates(&self) -> usize {
        mixing_candidate_count(self.mixing_supports)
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
        self.forward_with(input, self.configured_weighting(), device)
    }

    /// [`Self::forward`] with an explicit token weighting (the `plain_update` baseline runs the
    /// same weights with [`TokenWeighting::Plain`]).
    pub fn forward_with(
        &self,
        input: &HarmonizerInput,
        weighting: TokenWeighting,
        device: &Device,
    ) -> Result<Tensor<4>> {
        if self.geometry {
            bail!(
                "this harmonizer is geometry-conditioned (geometry = true): it needs the fitted scene's geometry (forward_geometry), not posed images alone"
            );
        }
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
            x = block.forward(x, views, context, weighting, None);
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
