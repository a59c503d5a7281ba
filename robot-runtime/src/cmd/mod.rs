//! One module per subcommand: `Args` (clap) and `run(args)`.

pub mod verify;
