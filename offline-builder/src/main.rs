//! plumb-build: the workstation pipeline that turns SLAM keyframes and a 3DGS map into one
//! deployable map bundle. One module per subcommand under `cmd/`.

mod build;
mod cmd;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// plumb-build: build and inspect plumb map bundles on the workstation.
///
/// A map bundle is one file holding everything the robot needs to localise on a site:
/// Gaussians, reference views (keyframes and renders), retrieval index, ALIKED features and
/// neural models. Copy it to the robot and check it there with `plumb-run verify`.
#[derive(Parser)]
#[command(name = "plumb-build", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Build a map bundle from keyframes (and a 3DGS PLY): renders, ALIKED, 3D points, retrieval, models.
    Build(cmd::build::Args),
    /// List a bundle's sections, sizes, counts and metadata.
    Inspect(cmd::inspect::Args),
    /// Write a small example bundle (one keyframe, two renders) to try inspect and verify on.
    ExampleBundle(cmd::example_bundle::Args),
    /// Generate the synthetic construction hall: DIR/mapping, DIR/query (dataset layout) and DIR/scene.toml.
    Synth(cmd::synth::Args),
    /// Render colour (name.color.png) and depth (name.depth.png, uint16 mm) from a 3DGS PLY at named poses.
    Render(cmd::render::Args),
    /// ALIKED keypoints, scores and descriptors of one image (--json for all values).
    Features(cmd::features::FeaturesArgs),
    /// Match two images' ALIKED features with LightGlue (default) or mutual nearest neighbours.
    Match(cmd::features::MatchArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Build(args) => cmd::build::run(args),
        Command::Inspect(args) => cmd::inspect::run(args),
        Command::ExampleBundle(args) => cmd::example_bundle::run(args),
        Command::Synth(args) => cmd::synth::run(args),
        Command::Render(args) => cmd::render::run(args),
        Command::Features(args) => cmd::features::run_features(args),
        Command::Match(args) => cmd::features::run_match(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line, the whole cause chain: "what failed: why".
            eprintln!("plumb-build: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
