//! plumb-synth: a synthetic construction hall with exact ground truth.
//!
//! [`generate`] builds the world for a preset and seed, drives a mapping run and a separate
//! localisation run through it, renders both with the analytic ray caster and the sensor
//! models, and writes `DIR/mapping` and `DIR/query` in the dataset layout plus
//! `DIR/scene.toml`. The output depends only on the configuration and the seed.
//!
//! Depends on plumb-geometry (poses, intrinsics) and plumb-dataset (the layout writers).

pub mod config;
pub mod font;
pub mod layout;
pub mod math;
pub mod noise;
pub mod output;
pub mod render;
pub mod scene;
pub mod sensor;
pub mod shade;
pub mod trajectory;
pub mod world;

use std::path::PathBuf;

pub use config::{Preset, SynthConfig};
pub use output::{GenerateOptions, SynthSummary, generate};

/// Why generation failed.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// The configuration cannot be honoured.
    #[error("synth config: {0}")]
    Config(String),
    /// The output folder exists and holds frames (use overwrite to replace them).
    #[error("{0}: already holds a dataset (pass --force to replace it)")]
    OutputExists(PathBuf),
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// Writing a dataset file failed.
    #[error(transparent)]
    Dataset(#[from] plumb_dataset::DatasetError),
}
