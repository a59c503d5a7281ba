//! One module per subcommand: `Args` (clap) and `run(args)`.

pub mod camera;
pub mod checks;
pub mod fix;
pub mod listen;
pub mod poses_format;
pub mod replay;
pub mod request_fix;
pub mod serve;
pub mod verify;
