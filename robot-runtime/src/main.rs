//! plumb-run: the on-robot localisation process. One module per subcommand under `cmd/`.

mod cmd;
mod config;
mod localiser;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// plumb-run: localise the robot against a plumb map bundle.
///
/// Continuous poses come from scene coordinate regression on every camera frame; a precision
/// fix (HGVL) is computed on request before a critical operation. Bundles are built on the
/// workstation with `plumb-build` and copied here as one file.
#[derive(Parser)]
#[command(name = "plumb-run", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Check a bundle completely (layout, every checksum, contents) and print a summary.
    ///
    /// Run it after copying a bundle to the robot. Exit code 0 when the bundle is sound,
    /// 2 with one line on stderr naming the file and the problem otherwise.
    Verify(cmd::verify::Args),
    /// Localise every frame of a recorded sequence in order and score it against its poses.
    ///
    /// Reports recall at the seed's thresholds (percent of all frames; failures count as
    /// misses), median errors and latency percentiles, as a table and with --report as JSON.
    /// --poses-out writes `name tx ty tz qx qy qz qw` (camera-to-world) per localised frame.
    Replay(cmd::replay::Args),
    /// Precision fix before a critical operation: K frames of the standing robot localised with
    /// HGVL and fused robustly, with their spread.
    ///
    /// Exit code 0 with a fix, 1 when the frames give none (too few localised, or they disagree
    /// beyond --max-rot-deg / --max-trans-m), 2 for bad input.
    Fix(cmd::fix::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Verify(args) => cmd::verify::run(args).map(|()| ExitCode::SUCCESS),
        Command::Replay(args) => cmd::replay::run(args).map(|()| ExitCode::SUCCESS),
        Command::Fix(args) => cmd::fix::run(args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("plumb-run: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
