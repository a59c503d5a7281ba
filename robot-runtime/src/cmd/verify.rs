use std::path::PathBuf;
use std::time::Instant;

use plumb_bundle::Bundle;

/// Arguments of `plumb-run verify`.
#[derive(clap::Args)]
pub struct Args {
    /// The bundle file.
    pub file: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let bundle = Bundle::open(&args.file)?;
    let opened = t0.elapsed();
    bundle.verify()?;
    let verified = t0.elapsed();
    let summary = bundle.summary();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", summary.table());
        println!(
            "verify: ok ({} sections, all checksums match; open {:.2} ms, verify {:.1} ms)",
            summary.sections.len(),
            opened.as_secs_f64() * 1e3,
            verified.as_secs_f64() * 1e3
        );
    }
    Ok(())
}
