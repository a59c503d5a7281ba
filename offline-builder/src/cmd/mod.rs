//! One module per subcommand: `Args` (clap) and `run(args)`.

pub mod inspect;
pub mod example_bundle;
pub mod features;
pub mod synth;
pub mod render;
