//! One module per subcommand: `Args` (clap) and `run(args)`.

pub mod build;
pub mod eval;
pub mod example_bundle;
pub mod features;
pub mod import;
pub mod inspect;
pub mod recode;
pub mod register_depth;
pub mod render;
pub mod synth;
pub mod train_gaussians;
