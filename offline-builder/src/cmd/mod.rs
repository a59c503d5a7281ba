//! One module per subcommand: `Args` (clap) and `run(args)`.

pub mod build;
pub mod inspect;
pub mod example_bundle;
pub mod synth;
pub mod render;
pub mod features;
