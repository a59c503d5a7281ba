use std::path::PathBuf;

use plumb_bundle::Bundle;

/// Arguments of `plumb-build inspect`.
#[derive(clap::Args)]
pub struct Args {
    /// The bundle file.
    pub file: PathBuf,
    /// Print JSON (sections, sizes, counts, metadata) instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Opens the bundle (layout checks only; `plumb-run verify` checks every checksum) and prints it.
pub fn run(args: Args) -> anyhow::Result<()> {
    let bundle = Bundle::open(&args.file)?;
    let summary = bundle.summary();
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&summary)?)?;
    } else {
        out!("{}", summary.table())?;
    }
    Ok(())
}
