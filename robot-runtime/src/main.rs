//! plumb-run: the on-robot localisation process. One module per subcommand under `cmd/`.

/// Standard output that a closed pipe (`plumb-run ... | head`) ends quietly instead of with a
/// panic: `out!` / `outln!` return [`plumb_report::stdout::StdoutError`] (see that module).
macro_rules! out {
    ($($arg:tt)*) => { plumb_report::stdout::write(format_args!($($arg)*)).map_err(anyhow::Error::from) };
}
macro_rules! outln {
    ($($arg:tt)*) => { plumb_report::stdout::write(format_args!("{}\n", format_args!($($arg)*))).map_err(anyhow::Error::from) };
}

mod cmd;
mod config;
mod live;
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
    /// Reports recall at Ress et al.'s thresholds (percent of all frames; failures count as
    /// misses), median errors and latency percentiles, as a table and with --report as JSON.
    /// --poses-out writes `name tx ty tz qx qy qz qw` (camera-to-world) per localised frame.
    Replay(cmd::replay::Args),
    /// Precision fix before a critical operation: K frames of the standing robot localised with
    /// HGVL and fused robustly, with their spread.
    ///
    /// Exit code 0 with a fix, 1 when the frames give none (too few localised, or they disagree
    /// beyond --max-rot-deg / --max-trans-m), 2 for bad input.
    Fix(cmd::fix::Args),
    /// The on-robot service: camera frames in over iceoryx2, a pose for every frame out (SCR),
    /// precision fixes on request (HGVL), status heartbeat. Runs until SIGINT/SIGTERM.
    ///
    /// The bundle is loaded and checked before any service is offered (exit 2 with one line
    /// when it is not sound). Service names, the iceoryx2 prefix and the loop's budgets are in
    /// `[serve]` of configs/runtime.toml.
    Serve(cmd::serve::Args),
    /// Publish a dataset folder as the camera service (tests, demos, latency benchmarks), at
    /// its recorded rate or --rate, with capture stamps on CLOCK_MONOTONIC.
    Camera(cmd::camera::Args),
    /// Print the poses and status of a running `serve` (--json: one object per line) and a
    /// summary (with --sequence: recall and wrong poses against ground truth).
    Listen(cmd::listen::Args),
    /// Ask a running `serve` for a precision fix and print the response stream.
    ///
    /// Exit code 0 with a fix, 1 without one (the result code says why, or the deadline
    /// passed), 2 for bad input or when no `serve` runs under the prefix.
    RequestFix(cmd::request_fix::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Verify(args) => cmd::verify::run(args).map(|()| ExitCode::SUCCESS),
        Command::Replay(args) => cmd::replay::run(args).map(|()| ExitCode::SUCCESS),
        Command::Fix(args) => cmd::fix::run(args),
        Command::Serve(args) => cmd::serve::run(args),
        Command::Camera(args) => cmd::camera::run(args).map(|()| ExitCode::SUCCESS),
        Command::Listen(args) => cmd::listen::run(args).map(|()| ExitCode::SUCCESS),
        Command::RequestFix(args) => cmd::request_fix::run(args),
    };
    match result {
        Ok(code) => code,
        Err(e) if plumb_report::stdout::is_closed(e.as_ref()) => ExitCode::from(plumb_report::stdout::CLOSED_STATUS),
        Err(e) => {
            eprintln!("plumb-run: error: {}", one_line(&e));
            ExitCode::from(2)
        }
    }
}

/// The cause chain on one line, each fact once: a cause whose text its parent already shows
/// (thiserror messages that print their `source`) is left out, and a parent that only names
/// what its cause names again ("hall.plumb" over "hall.plumb: bad magic") gives way to it.
fn one_line(e: &anyhow::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    for cause in e.chain() {
        let text = cause.to_string().replace('\n', " ");
        let text = text.trim();
        if text.is_empty() || parts.iter().any(|p| p.contains(text)) {
            continue;
        }
        if parts.last().is_some_and(|last| text.starts_with(last.as_str())) {
            parts.pop();
        }
        parts.push(text.to_string());
    }
    // A message that names its path twice ("hall.plumb: hall.plumb: ...") says it once.
    let joined = parts.join(": ");
    let mut segments: Vec<&str> = Vec::new();
    for seg in joined.split(": ") {
        if segments.last() != Some(&seg) {
            segments.push(seg);
        }
    }
    segments.join(": ")
}

#[cfg(test)]
mod tests {
    use super::one_line;

    #[test]
    fn each_cause_is_said_once() {
        let io = || std::io::Error::new(std::io::ErrorKind::IsADirectory, "Is a directory (os error 21)");
        // A thiserror-style message that prints its source, and the source in the chain again.
        #[derive(Debug)]
        struct Shows(std::io::Error);
        impl std::fmt::Display for Shows {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                write!(f, "/tmp/r.json: {}", self.0)
            }
        }
        impl std::error::Error for Shows {
            fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
                Some(&self.0)
            }
        }
        let e = anyhow::Error::new(Shows(io()));
        assert_eq!(one_line(&e), "/tmp/r.json: Is a directory (os error 21)");
        let e = anyhow::Error::new(Shows(io())).context("writing the report");
        assert_eq!(one_line(&e), "writing the report: /tmp/r.json: Is a directory (os error 21)");
        // A context that only names the path its cause names again.
        let e = anyhow::anyhow!("hall.plumb: bad magic").context("hall.plumb");
        assert_eq!(one_line(&e), "hall.plumb: bad magic");
        let e = anyhow::anyhow!("site.plumb: site.plumb: no neural_model `scr/encoder` section");
        assert_eq!(one_line(&e), "site.plumb: no neural_model `scr/encoder` section");
        let e = anyhow::anyhow!("line one\nline two");
        assert_eq!(one_line(&e), "line one line two");
    }
}
