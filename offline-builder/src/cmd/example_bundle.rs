use std::path::PathBuf;

/// Arguments of `plumb-build example-bundle`.
#[derive(clap::Args)]
pub struct Args {
    /// Where to write the bundle.
    #[arg(long, default_value = "example.plumb")]
    pub out: PathBuf,
}

/// Writes the small example bundle of plumb-bundle (for trying `inspect` and `verify`).
pub fn run(args: Args) -> anyhow::Result<()> {
    let path = plumb_bundle::example::write_example(&args.out)?;
    outln!("wrote {}", path.display())?;
    Ok(())
}
