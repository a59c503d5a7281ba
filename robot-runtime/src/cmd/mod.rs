//! One module per subcommand: `Args` (clap) and `run(args)`.

pub mod replay;
pub mod verify;
