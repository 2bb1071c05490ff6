//! Harmonizer sizes (docs/method.md §4.4): the paper's LaCT model for reference and small CPU sizes.
//! [`HarmonizerConfig::parameter_count`] counts parameters from the configuration alone, so the
//! 0.31 B paper model can be sized without building it.

use serde::{Deserialize, Serialize};

/// Architecture and input size of a LaCT harmonizer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HarmonizerConfig {
    /// Token width d.
    pub dim: usize,
    /// Blocks L.
    pub layers: usize,
    /// Patch side p (pixels); tokens carry 12·p² raw values.
    pub patch: usize,
    /// Head size of the per-view attention (64 in the paper).
    pub attention_head_dim: usize,
    /// Hidden width multiplier r of the SwiGLU fast weights (`inter_multi`, 2).
    pub ttt_inter_multi: usize,
    /// Base token learning rate η (softplus⁻¹(base) is added to the lr head's output; 0.01).
    pub ttt_base_lr: f64,
    /// Newton–Schulz iterations of the Muon update (5).
    pub muon_steps: usize,
    /// Square image side S the model runs at (multiple of `patch`).
    pub image_size: usize,
    /// Mask-aware update: per-token weight β = σ(⟨q,k⟩) (docs/method.md D1); `false` is LaCT's
    /// plain update (β ≡ 1, ablation f).
    pub mask_aware: bool,
    /// Geometry-conditioned harmonizer (issue 15, docs/harmonizer.md): the tokens live in the
    /// target's pixel grid and carry the fitted scene's evidence (warped supports, render,
    /// prior); the head predicts a residual over the geometric prior (zero-initialised, so an
    /// untrained model returns the prior). `false` is the paper's pure LaCT (novel-view
    /// synthesis from posed images), for pre-trained checkpoints on a GPU.
    #[serde(default)]
    pub geometry: bool,
    /// With `geometry`: which views enter as context tokens.
    #[serde(default)]
    pub geometry_context: GeometryContext,
    /// With `geometry`: multiply each context token's β by its evidence coverage (share of
    /// the patch's pixels with a valid warp and a visible target pixel; for the target's own
    /// tokens, the visible share): tokens with nothing to teach write nothing. A deviation
    /// from docs/method.md D1 (β = σ(⟨q,k⟩) alone), measured in docs/harmonizer.md.
    #[serde(default)]
    pub coverage_weights: bool,
    /// With `geometry`: the mixing head (docs/harmonizer.md "Mixing head") over this many
    /// support warps. Besides the RGB residual the head predicts, per pixel, one coefficient
    /// per candidate fill — the corrected render, the locally corrected render
    /// ([`super::fill::local_correction`]) and each of the first `mixing_supports` corrected
    /// warps (the prior where a warp is invalid) — and the output is
    /// `prior + residual + Σ a_c (candidate_c − prior)`; the target's tokens carry the
    /// candidates ([`MIXING_CHANNELS_BASE`] + [`MIXING_CHANNELS_PER_SUPPORT`] per support).
    /// 0 is the residual head alone.
    #[serde(default)]
    pub mixing_supports: usize,
}

/// The context-token form of the geometry-conditioned harmonizer (two measured designs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GeometryContext {
    /// The target's tokens (with the aggregate prior) and one target-aligned token view per
    /// warped support: the TTT writes warp → target pairs at visible pixels into the fast
    /// weights, so appearance changes between views can be learned in context.
    #[default]
    Warps,
    /// The target's tokens alone, carrying the prior aggregate (mean of valid warps, coverage,
    /// spread): the TTT writes only the target's own visible pixels.
    Aggregate,
}

/// Per-pixel channels of a geometry-conditioned token: rays (9), evidence colour (3: the warp,
/// or the prior on the target's tokens), evidence validity (1), target colour where visible (3),
/// visible flag (1), render colour (3), spread (1), and the appearance-corrected evidence (3:
/// the warp, or on the target's tokens the render, times the gain that maps it onto the
/// target's visible pixels). Colours enter as 2c − 1.
pub const GEOMETRY_CHANNELS: usize = 24;
/// Extra per-pixel channels of a mixing-head token: the locally corrected render (3).
pub const MIXING_CHANNELS_BASE: usize = 3;
/// Extra per-pixel channels per mixed support: its corrected warp colour (3) and validity (1).
pub const MIXING_CHANNELS_PER_SUPPORT: usize = 4;
/// Candidate fills of the mixing head besides the warps: the corrected render and the locally
/// corrected render.
pub const MIXING_BASE_CANDIDATES: usize = 2;
/// Per-pixel channels of a geometry token with the mixing head over `supports` supports
/// ([`GEOMETRY_CHANNELS`] when `supports` is 0).
pub fn geometry_token_channels(supports: usize) -> usize {
    GEOMETRY_CHANNELS
        + if supports > 0 {
            MIXING_CHANNELS_BASE + MIXING_CHANNELS_PER_SUPPORT * supports
        } else {
            0
        }
}

/// Candidate fills the mixing head weighs over `supports` supports (0: no mixing head).
pub fn mixing_candidate_count(supports: usize) -> usize {
    if supports > 0 {
        MIXING_BASE_CANDIDATES + supports
    } else {
        0
    }
}

/// Per-pixel channels of a pure LaCT token: rays (9) and colour (3).
pub const LACT_CHANNELS: usize = 12;

impl HarmonizerConfig {
    /// The paper's model (`lact_l24_d768_ttt2x`, ≈ 312.3 M parameters) at 512².
    pub fn paper() -> Self {
        Self {
            dim: 768,
            layers: 24,
            patch: 8,
            attention_head_dim: 64,
            ttt_inter_multi: 2,
            ttt_base_lr: 0.01,
            muon_steps: 5,
            image_size: 512,
            mask_aware: true,
            geometry: false,
            geometry_context: GeometryContext::Warps,
            coverage_weights: false,
            mixing_supports: 0,
        }
    }

    /// H-S (docs/method.md §4.4): d 64, 2 blocks, ≈ 0.243 M parameters, 128².
    pub fn small_cpu() -> Self {
        Self {
            dim: 64,
            layers: 2,
            attention_head_dim: 16,
            image_size: 128,
            ..Self::paper()
        }
    }

    /// H-M: d 128, 4 blocks, ≈ 1.57 M parameters, 128².
    pub fn medium_cpu() -> Self {
        Self {
            dim: 128,
            layers: 4,
            attention_head_dim: 32,
            image_size: 128,
            ..Self::paper()
        }
    }

    /// The H-S topology shrunk to d 16, one block, 16² (two tokens a side): the smallest size
    /// that runs every component, for unit tests, where speed matters and quality does not.
    pub fn test_size() -> Self {
        Self {
            dim: 16,
            layers: 1,
            attention_head_dim: 8,
            image_size: 16,
            ..Self::small_cpu()
        }
    }

    /// Attention heads (`dim / attention_head_dim`).
    pub fn attention_heads(&self) -> usize {
        self.dim / self.attention_head_dim
    }

    /// Fast-weight hidden width r·d.
    pub fn ttt_hidden(&self) -> usize {
        self.ttt_inter_multi * self.dim
    }

    /// Tokens per view, (S/p)².
    pub fn tokens_per_view(&self) -> usize {
        (self.image_size / self.patch).pow(2)
    }

    /// Per-pixel channels of a token ([`LACT_CHANNELS`], or [`GEOMETRY_CHANNELS`] with
    /// `geometry`).
    pub fn token_channels(&self) -> usize {
        if self.geometry {
            geometry_token_channels(self.mixing_supports)
        } else {
            LACT_CHANNELS
        }
    }

    /// Candidate fills the mixing head weighs (0 without it).
    pub fn mixing_candidates(&self) -> usize {
        if self.geometry {
            mixing_candidate_count(self.mixing_supports)
        } else {
            0
        }
    }

    /// Head outputs per pixel: RGB (3) and one coefficient per mixing candidate.
    pub fn head_outputs_per_pixel(&self) -> usize {
        3 + self.mixing_candidates()
    }

    /// Raw values per token: [`Self::token_channels`] × p².
    pub fn raw_token_len(&self) -> usize {
        self.token_channels() * self.patch * self.patch
    }

    /// Parameters of one block: LayerNorm gains, per-view attention (qkv, q/k RMS gains, output),
    /// the TTT layer (qkv, lr head with bias, W0/W1/W2, output RMS gain, output) and the MLP.
    pub fn block_parameter_count(&self) -> usize {
        let d = self.dim;
        let rh = self.ttt_hidden();
        let attention = d * 3 * d + 2 * self.attention_head_dim + d * d;
        let ttt = d * 3 * d + (d * 3 + 3) + 3 * d * rh + d + d * d;
        let mlp = 2 * d * 4 * d;
        3 * d + attention + ttt + mlp
    }

    /// All parameters: tokenizer (linear + LayerNorm gain), blocks, head (LayerNorm gain + linear).
    pub fn parameter_count(&self) -> usize {
        let d = self.dim;
        let tokenizer = self.raw_token_len() * d + d;
        let head = d + d * self.head_outputs_per_pixel() * self.patch * self.patch;
        tokenizer + self.layers * self.block_parameter_count() + head
    }

    /// Checks the shape constraints; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.dim == 0 || self.layers == 0 || self.patch == 0 {
            return Err("harmonizer dim, layers and patch must be positive".into());
        }
        if self.attention_head_dim == 0 || !self.dim.is_multiple_of(self.attention_head_dim) {
            return Err(format!(
                "harmonizer dim {} must be a multiple of attention_head_dim {}",
                self.dim, self.attention_head_dim
            ));
        }
        if self.image_size == 0 || !self.image_size.is_multiple_of(self.patch) {
            return Err(format!(
                "harmonizer image_size {} must be a positive multiple of patch {}",
                self.image_size, self.patch
            ));
        }
        if self.ttt_inter_multi == 0 || self.muon_steps == 0 {
            return Err("harmonizer ttt_inter_multi and muon_steps must be positive".into());
        }
        if self.mixing_supports > 0 && !self.geometry {
            return Err("harmonizer mixing_supports needs geometry = true".into());
        }
        if !(self.ttt_base_lr > 0.0 && self.ttt_base_lr.is_finite()) {
            return Err(format!(
                "harmonizer ttt_base_lr {} must be positive",
                self.ttt_base_lr
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameter_counts_match_the_method() {
        // docs/method.md §4.4: 12.98 M per block and ≈ 312.3 M for the paper model; H-S 90 595 per
        // block, ≈ 0.243 M; H-M 361 411 per block, ≈ 1.57 M.
        let paper = HarmonizerConfig::paper();
        assert_eq!(paper.block_parameter_count(), 12_981_635);
        assert!((paper.parameter_count() as f64 / 1e6 - 312.3).abs() < 0.05);
        assert_eq!(
            HarmonizerConfig::small_cpu().block_parameter_count(),
            90_595
        );
        assert!(
            (HarmonizerConfig::small_cpu().parameter_count() as f64 / 1e6 - 0.243).abs() < 0.001
        );
        assert_eq!(
            HarmonizerConfig::medium_cpu().block_parameter_count(),
            361_411
        );
        assert!(
            (HarmonizerConfig::medium_cpu().parameter_count() as f64 / 1e6 - 1.57).abs() < 0.01
        );
        // Geometry tokens carry 24 channels instead of 12: only the embedding grows.
        let geometry = HarmonizerConfig {
            geometry: true,
            ..HarmonizerConfig::small_cpu()
        };
        assert_eq!(
            geometry.parameter_count() - HarmonizerConfig::small_cpu().parameter_count(),
            12 * 64 * 64
        );
        // The mixing head over 3 supports: 15 more channels in, 5 more outputs per pixel.
        let mixing = HarmonizerConfig {
            mixing_supports: 3,
            ..geometry.clone()
        };
        assert_eq!(
            mixing.parameter_count() - geometry.parameter_count(),
            15 * 64 * 64 + 5 * 64 * 64
        );
    }
}
