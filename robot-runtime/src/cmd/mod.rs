//! One module per subcommand: `Args` (clap) and `run(args)`.

pub mod fix;
pub mod replay;
pub mod verify;
