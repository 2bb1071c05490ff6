//! The LaCT multi-view harmonizer (method.md §4): a novel-view transformer whose large-chunk
//! test-time-training layers write the context views into fast weights — mask-aware, so hidden
//! (distractor) tokens barely write — and render the target view's pose.
//!
//! - [`config`]: sizes (paper 0.31 B, CPU H-S / H-M), parameter counts from the config;
//! - [`rays`]: pose normalisation, Plücker rays, patch tokens;
//! - [`ttt`]: Newton–Schulz, the fast-weight update, the TTT layer;
//! - [`model`]: blocks, head, validation of inputs;
//! - [`baselines`]: mean-colour fill and nearest-support copy (depth reprojection);
//! - [`checkpoint`]: safetensors weights with the config in the metadata.

pub mod baselines;
pub mod checkpoint;
pub mod config;
pub mod data;
pub mod masks;
pub mod model;
pub mod rays;
pub mod train;
pub mod ttt;

pub use config::HarmonizerConfig;
pub use model::{ContextView, Harmonizer, HarmonizerInput};
