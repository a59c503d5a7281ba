//! `plumb-build import`: a COLMAP model, TUM RGB-D sequence, nerfstudio capture or 7-Scenes
//! folder into the plumb dataset layout (poses camera-to-world, OpenCV axes).

use std::path::PathBuf;

use crate::build::Log;
use crate::import::{self, Source};

/// Source formats.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// COLMAP: images/ and sparse/0/{cameras,images}.{bin,txt}.
    Colmap,
    /// TUM RGB-D: rgb.txt, depth.txt, groundtruth.txt, rgb/, depth/.
    Tum,
    /// nerfstudio: transforms.json and the images it names.
    Nerfstudio,
    /// 7-Scenes layout (plumb's own): validated and copied with its frame names.
    #[value(name = "7scenes")]
    SevenScenes,
}

/// Arguments of `plumb-build import`.
#[derive(clap::Args)]
pub struct Args {
    /// Format of SRC.
    #[arg(long, value_enum)]
    pub from: Format,
    /// The tool's own output folder.
    pub src: PathBuf,
    /// Dataset folder to write (must be empty or absent unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Colour intrinsics `fx,fy,cx,cy[,k1,k2,p1,p2,k3]` (OpenCV, pixel centres at integers);
    /// TUM needs them (or SRC/camera.txt), and 7-Scenes without camera-intrinsics.txt (585,585,320,240).
    #[arg(long, value_parser = parse_intrinsics)]
    pub intrinsics: Option<Intrinsics>,
    /// 7scenes: only the frames whose numbers are in these inclusive ranges, e.g.
    /// `150-164,185-199` (a map / query split of one recording).
    #[arg(long, value_parser = parse_frame_ranges)]
    pub frames: Option<import::FrameRanges>,
    /// TUM: largest colour-to-depth and colour-to-ground-truth time difference, seconds.
    #[arg(long, default_value_t = 0.02)]
    pub max_dt: f64,
    /// Replace a non-empty --out.
    #[arg(long)]
    pub force: bool,
    /// No progress bar or notes.
    #[arg(long)]
    pub quiet: bool,
}

/// Parsed `--intrinsics`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics(pub plumb_geometry::Pinhole, pub Option<[f64; 5]>);

fn parse_frame_ranges(s: &str) -> Result<import::FrameRanges, String> {
    s.parse()
}

fn parse_intrinsics(s: &str) -> Result<Intrinsics, String> {
    import::parse_intrinsics(s).map(|(k, d)| Intrinsics(k, d))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let log = Log::new(args.quiet);
    if !(args.max_dt.is_finite() && args.max_dt >= 0.0) {
        anyhow::bail!("--max-dt {} must be a non-negative number of seconds", args.max_dt);
    }
    let intrinsics = args.intrinsics.map(|Intrinsics(k, d)| (k, d));
    let source: Source = match args.from {
        Format::Tum => import::tum::read(&args.src, args.max_dt, intrinsics)?,
        Format::Colmap | Format::Nerfstudio if intrinsics.is_some() => {
            anyhow::bail!("--intrinsics: {} models hold their own camera", if args.from == Format::Colmap { "COLMAP" } else { "nerfstudio" })
        }
        Format::Colmap => import::colmap::read(&args.src)?,
        Format::Nerfstudio => import::nerfstudio::read(&args.src)?,
        Format::SevenScenes => {
            let bar = log.bar(0, "copying files");
            let s = import::seven_scenes::import(&args.src, &args.out, intrinsics, args.frames.as_ref(), args.force, &bar)?;
            report(&s, &args)?;
            return Ok(());
        }
    };
    for note in &source.notes {
        log.line(note);
    }
    let bar = log.bar(source.frames.len() as u64, "copying frames");
    let s = import::write_dataset(&source, &args.out, args.force, &bar)?;
    report(&s, &args)?;
    Ok(())
}

fn report(s: &import::Summary, args: &Args) -> anyhow::Result<()> {
    outln!(
        "imported {} frames ({}x{}, {} with depth, {} with poses) from {} into {}",
        s.frames,
        s.width,
        s.height,
        s.with_depth,
        s.with_pose,
        args.src.display(),
        args.out.display()
    )
}
