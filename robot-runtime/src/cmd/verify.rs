use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use plumb_bundle::{Bundle, SectionKind, contract};

/// Arguments of `plumb-run verify`.
#[derive(clap::Args)]
pub struct Args {
    /// The bundle file.
    pub file: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Check the file format only (layout, checksums, manifest), not that it is a map the
    /// localisers can serve: for example bundles and tools.
    #[arg(long)]
    pub format_only: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let bundle = Arc::new(Bundle::open(&args.file)?);
    let opened = t0.elapsed();
    bundle.verify()?;
    let verified = t0.elapsed();
    let serves = if args.format_only { None } else { Some(serves(&bundle)?) };
    let summary = bundle.summary();
    if args.json {
        let mut v = serde_json::to_value(&summary)?;
        if let Some(s) = &serves {
            v["serves"] = serde_json::json!({ "hgvl": true, "scr": s.scr });
        }
        outln!("{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        out!("{}", summary.table())?;
        if let Some(s) = &serves {
            outln!("serves: HGVL (precision fix){}", if s.scr { ", SCR (continuous pose)" } else { "; no SCR (built without [scr])" })?;
        }
        outln!(
            "verify: ok ({} sections, all checksums match; open {:.2} ms, verify {:.1} ms)",
            summary.sections.len(),
            opened.as_secs_f64() * 1e3,
            verified.as_secs_f64() * 1e3
        )?;
    }
    Ok(())
}

struct Serves {
    scr: bool,
}

/// What `replay` and `fix` check when they open the map, without starting ONNX Runtime: a
/// bundle that passes `verify` opens on the robot.
fn serves(bundle: &Arc<Bundle>) -> anyhow::Result<Serves> {
    plumb_hgvl::ReferenceMap::new(bundle)?;
    let scr_sections = [
        bundle.section_named(SectionKind::NeuralModel, contract::SCR_ENCODER).is_some(),
        bundle.section_named(SectionKind::ScrHead, contract::SCR_HEAD).is_some(),
        bundle.section_named(SectionKind::ScrNormalisation, contract::SCR_NORMALISATION).is_some(),
    ];
    anyhow::ensure!(
        scr_sections.iter().all(|&s| s) || scr_sections.iter().all(|&s| !s),
        "{}: some SCR sections are missing (scr/encoder, scr/head, scr must come together)",
        bundle.path().display()
    );
    Ok(Serves { scr: scr_sections[0] })
}
