//! Fitting Gaussians to posed photos: configuration, parameters with per-tensor Adam, density
//! control, loss, exposure, the training loop with its method strategies, checkpoints and
//! evaluation.

pub mod checkpoint;
pub mod config;
pub mod density;
pub mod density_control;
pub mod density_device;
pub mod density_host;
pub mod eval;
pub mod exposure;
pub mod harmonize;
pub mod harmonize_scores;
pub mod harmonize_tune;
pub mod held_out;
pub mod loss;
pub mod params;
pub mod profile;
pub mod run_length;
pub mod schedule;
pub mod shrink_trial;
pub mod sizing;
pub mod sizing_final;
pub mod sizing_step;
pub mod stages;
pub mod strategy;
pub mod support;
pub mod trainer;
pub mod view;

pub use config::TrainConfig;
pub use trainer::{StepResult, TrainView, Trainer};
