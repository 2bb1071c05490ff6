//! The LaCT multi-view harmonizer (docs/method.md §4): a novel-view transformer whose large-chunk
//! test-time-training layers write the context views into fast weights — mask-aware, so hidden
//! (distractor) tokens barely write — and render the target view's pose.
//!
//! Two forms share the network (docs/harmonizer.md): the paper's pure LaCT (posed images in,
//! novel view out; `geometry = false`) and the geometry-conditioned harmonizer this project
//! trains on a CPU (`geometry = true`): tokens in the target's grid carry the fitted scene's
//! evidence and the head predicts a residual over the geometric prior.
//!
//! - [`config`]: sizes (paper 0.31 B, CPU H-S / H-M), parameter counts from the config;
//! - [`rays`]: pose normalisation, Plücker rays, patchifying;
//! - [`warp`]: supports warped into the target grid through rendered depth, the prior;
//! - [`ttt`]: Newton–Schulz, the fast-weight update, the TTT layer;
//! - [`model`]: blocks, heads, validation of inputs;
//! - [`data`], [`masks`], [`geometry`]: training views, random masks, cached geometry fits;
//! - [`train`], [`evaluate`]: the trainer, held-out evaluation against the baselines;
//! - [`baselines`]: mean-colour fill and nearest-support copy (depth reprojection);
//! - [`checkpoint`]: safetensors weights with the config in the metadata.

pub mod baselines;
pub mod checkpoint;
pub mod config;
pub mod data;
pub mod evaluate;
pub mod fill;
pub mod geometry;
pub mod masks;
pub mod model;
pub mod rays;
pub mod session;
pub mod shipped;
pub mod train;
pub mod ttt;
pub mod warp;

pub use config::HarmonizerConfig;
pub use model::{ContextView, GeometryInput, Harmonizer, HarmonizerInput};
