//! plumb-build as a library: the build pipeline ([`build`]) and one module per subcommand
//! ([`cmd`]); `src/main.rs` only calls [`main`]. Tests call [`build::run`] directly.

/// Standard output that a closed pipe (`plumb-build ... | head`) ends quietly instead of with a
/// panic: `out!` / `outln!` return [`plumb_report::stdout::StdoutError`] (see that module).
macro_rules! out {
    ($($arg:tt)*) => { plumb_report::stdout::write(format_args!($($arg)*)).map_err(anyhow::Error::from) };
}
macro_rules! outln {
    ($($arg:tt)*) => { plumb_report::stdout::write(format_args!("{}\n", format_args!($($arg)*))).map_err(anyhow::Error::from) };
}

pub mod build;
pub mod cmd;
pub mod depth_registration;
pub mod eval;
pub mod import;
pub mod named_poses;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// plumb-build: build and inspect plumb map bundles on the workstation.
///
/// A map bundle is one file holding everything the robot needs to localise on a site:
/// Gaussians, reference views (keyframes and renders), retrieval index, ALIKED features and
/// neural models. Copy it to the robot and check it there with `plumb-run verify`.
#[derive(Parser)]
#[command(name = "plumb-build", version, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Build a map bundle from keyframes (and a 3DGS PLY): renders, ALIKED, 3D points, retrieval, models.
    Build(cmd::build::Args),
    /// List a bundle's sections, sizes, counts and metadata.
    Inspect(cmd::inspect::Args),
    /// Rewrite a bundle's keypoints and local descriptors in other encodings (size / accuracy measurements).
    Recode(cmd::recode::Args),
    /// Write a small example bundle (one keyframe, two renders) to try inspect and verify on.
    ExampleBundle(cmd::example_bundle::Args),
    /// Generate the synthetic construction hall: DIR/mapping, DIR/query (dataset layout) and DIR/scene.toml.
    Synth(cmd::synth::Args),
    /// Train 3D Gaussians on a dataset folder (RGB-D init, L1 + D-SSIM + depth, exposure compensation), INRIA PLY out.
    TrainGaussians(cmd::train_gaussians::Args),
    /// Render colour (name.color.png) and depth (name.depth.png, uint16 mm) from a 3DGS PLY at named poses.
    Render(cmd::render::Args),
    /// ALIKED keypoints, scores and descriptors of one image (--json for all values).
    Features(cmd::features::FeaturesArgs),
    /// Match two images' ALIKED features with LightGlue (default) or mutual nearest neighbours.
    Match(cmd::features::MatchArgs),
    /// Estimate where the depth camera sits relative to the colour camera (dataset.toml's `depth.colour_from_depth`) from matches between frames.
    RegisterDepth(cmd::register_depth::Args),
    /// Import a COLMAP model, TUM RGB-D sequence, nerfstudio capture or 7-Scenes folder into the dataset layout.
    Import(cmd::import::Args),
    /// Ress et al.'s protocol: build bundles (a) keyframes only and (b) with renders, replay the query run with HGVL and SCR, write report.md, report.json and plots.
    Eval(cmd::eval::Args),
}

/// Runs one parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Build(args) => cmd::build::run(args),
        Command::Inspect(args) => cmd::inspect::run(args),
        Command::Recode(args) => cmd::recode::run(args),
        Command::ExampleBundle(args) => cmd::example_bundle::run(args),
        Command::Synth(args) => cmd::synth::run(args),
        Command::TrainGaussians(args) => cmd::train_gaussians::run(args),
        Command::Render(args) => cmd::render::run(args),
        Command::Features(args) => cmd::features::run_features(args),
        Command::Match(args) => cmd::features::run_match(args),
        Command::RegisterDepth(args) => cmd::register_depth::run(args),
        Command::Import(args) => cmd::import::run(args),
        Command::Eval(args) => cmd::eval::run(args),
    }
}

/// The process: parse, run, and on failure one line `plumb-build: error: <causes>`, exit 2.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    private_runtime_dir();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if plumb_report::stdout::is_closed(e.as_ref()) => ExitCode::from(plumb_report::stdout::CLOSED_STATUS),
        Err(e) => {
            eprintln!("plumb-build: error: {}", one_line(&e));
            ExitCode::from(2)
        }
    }
}

/// The cause chain on one line, "what failed: why", without repeats: a cause whose text its
/// context already holds (`path: Is a directory` over `Is a directory`) or a context that the
/// cause repeats (`hall.plumb` over `hall.plumb: ...`) is said once.
pub fn one_line(e: &anyhow::Error) -> String {
    let parts: Vec<String> = e.chain().map(|c| c.to_string()).collect();
    let mut acc = String::new();
    for part in parts.iter().rev() {
        if acc.is_empty() {
            acc = part.clone();
        } else if acc.contains(part.as_str()) || part.is_empty() {
            continue;
        } else if part.ends_with(acc.as_str()) {
            acc = part.clone();
        } else {
            acc = format!("{part}: {acc}");
        }
    }
    acc
}

/// The Vulkan loader (probed by wgpu) complains "XDG_RUNTIME_DIR is invalid or not set" on
/// every probe when there is no usable runtime dir; give the process a private one then
/// (as scripts/demo.sh does), and leave a valid one alone.
#[allow(unsafe_code)] // set_var: the one call below, made before any other thread exists.
fn private_runtime_dir() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let valid = std::env::var_os("XDG_RUNTIME_DIR")
        .is_some_and(|d| std::fs::metadata(&d).is_ok_and(|m| m.is_dir() && m.uid() == current_uid() && m.permissions().mode() & 0o077 == 0));
    if valid {
        return;
    }
    let dir = std::env::temp_dir().join(format!("plumb-build-runtime-{}", current_uid()));
    if std::fs::create_dir_all(&dir).is_ok() && std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).is_ok() {
        // SAFETY: called from `main` before any other thread exists (clap parsing is single-threaded).
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
    }
}

/// This process's user id, read from /proc (no libc call).
fn current_uid() -> u32 {
    std::fs::metadata("/proc/self").map(|m| std::os::unix::fs::MetadataExt::uid(&m)).unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_line_says_each_cause_once() {
        let io = std::io::Error::from_raw_os_error(21);
        let inner = anyhow::Error::new(io).context(format!("out/x: {}", std::io::Error::from_raw_os_error(21)));
        assert_eq!(one_line(&inner), "out/x: Is a directory (os error 21)");
        let e = anyhow::anyhow!("hall.plumb: table checksum mismatch").context("hall.plumb");
        assert_eq!(one_line(&e), "hall.plumb: table checksum mismatch");
        let e = anyhow::anyhow!("no such file").context("writing hall.plumb");
        assert_eq!(one_line(&e), "writing hall.plumb: no such file");
    }
}
