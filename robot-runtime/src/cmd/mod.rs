//! One module per subcommand: `Args` (clap) and `run(args)`.

pub mod checks;
pub mod fix;
pub mod replay;
pub mod serve;
pub mod verify;
