//! `plumb-build features` and `plumb-build match`: ALIKED keypoints of one image and
//! LightGlue / nearest-neighbour matches of two, with the reference's defaults
//! (detection threshold 0.2, NMS radius 2, no resize unless --width is given).

use std::path::{Path, PathBuf};

use anyhow::Context;
use plumb_features::{Aliked, AlikedOptions, Features, LightGlue, LightGlueOptions, MatchInput, NnOptions, RgbImage};
use serde_json::json;

/// Extraction options shared by `features` and `match`.
#[derive(clap::Args, Clone)]
pub struct ExtractArgs {
    /// ALIKED variant: aliked-n16, aliked-t16, aliked-n32 or aliked-n16rot.
    #[arg(long, default_value = "aliked-n16")]
    pub model: String,
    /// Keep at most N keypoints (the best by score).
    #[arg(long)]
    pub max_keypoints: Option<usize>,
    /// Resize to this width first (aspect kept); keypoints are still given in input pixels.
    #[arg(long)]
    pub width: Option<usize>,
    /// Keypoint score threshold; 0 with --max-keypoints takes exactly the top N.
    #[arg(long, default_value_t = 0.2)]
    pub threshold: f32,
}

/// Arguments of `plumb-build features`.
#[derive(clap::Args)]
pub struct FeaturesArgs {
    /// Image file (PNG or JPEG).
    pub image: PathBuf,
    #[command(flatten)]
    pub extract: ExtractArgs,
    /// Print {"width","height","keypoints","scores","descriptors"} as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Matcher choice of `plumb-build match`.
#[derive(clap::ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum Matcher {
    Lightglue,
    Nn,
}

/// Arguments of `plumb-build match`.
#[derive(clap::Args)]
pub struct MatchArgs {
    pub image_a: PathBuf,
    pub image_b: PathBuf,
    #[command(flatten)]
    pub extract: ExtractArgs,
    #[arg(long, value_enum, default_value = "lightglue")]
    pub matcher: Matcher,
    /// Print {"matches":[[i,j],...],"scores":[...]} as JSON (indices into `features` output).
    #[arg(long)]
    pub json: bool,
}

/// Largest side and area an image may have here (input or resized): past these the image
/// buffers and ALIKED's full-resolution feature maps do not fit a workstation's memory.
pub const MAX_SIDE: usize = 8192;
pub const MAX_PIXELS: usize = 40_000_000;

/// Refuses sizes past [`MAX_SIDE`] / [`MAX_PIXELS`]; `what` names the value (`--width`, the file).
pub fn check_size(what: &str, width: usize, height: usize) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=MAX_SIDE).contains(&width) && (1..=MAX_SIDE).contains(&height) && width * height <= MAX_PIXELS,
        "{what}: {width}x{height} px is out of range (each side 1..={MAX_SIDE}, at most {} Mpx)",
        MAX_PIXELS / 1_000_000
    );
    Ok(())
}

fn extract(aliked: &mut Aliked, path: &Path, width: Option<usize>) -> anyhow::Result<Features> {
    // The header's size first: a huge image fails here, not in an allocation.
    let (w0, h0) = image::image_dimensions(path).with_context(|| format!("{}", path.display()))?;
    check_size(&path.display().to_string(), w0 as usize, h0 as usize)?;
    if let Some(w) = width {
        let h = ((h0 as f64 * w as f64 / w0 as f64).round() as usize).max(1);
        check_size(&format!("--width {w}"), w, h)?;
    }
    let img = RgbImage::open(path)?;
    let Some(w) = width.filter(|&w| w != img.width) else {
        return Ok(aliked.extract(&img)?);
    };
    let small = img.resized_to_width(w)?;
    let mut f = aliked.extract(&small).with_context(|| format!("extracting {}", path.display()))?;
    // Back to input pixels as the reference: (k + 0.5) / scale - 0.5.
    let (sx, sy) = (small.width as f32 / img.width as f32, small.height as f32 / img.height as f32);
    for k in &mut f.keypoints {
        *k = [(k[0] + 0.5) / sx - 0.5, (k[1] + 0.5) / sy - 0.5];
    }
    f.width = img.width;
    f.height = img.height;
    Ok(f)
}

fn extractor(a: &ExtractArgs) -> anyhow::Result<Aliked> {
    anyhow::ensure!(a.threshold.is_finite() && (0.0..=1.0).contains(&a.threshold), "--threshold {}: expected a number in [0, 1]", a.threshold);
    if let Some(n) = a.max_keypoints {
        anyhow::ensure!((1..=1_000_000).contains(&n), "--max-keypoints {n}: expected 1..=1000000");
    }
    let opts = AlikedOptions { model: a.model.clone(), ..Default::default() }.with_limits(a.threshold, a.max_keypoints);
    Ok(Aliked::new(opts)?)
}

pub fn run_features(args: FeaturesArgs) -> anyhow::Result<()> {
    let mut aliked = extractor(&args.extract)?;
    let f = extract(&mut aliked, &args.image, args.extract.width)?;
    if args.json {
        let descriptors: Vec<&[f32]> = (0..f.len()).map(|i| f.descriptor(i)).collect();
        let out = json!({"width": f.width, "height": f.height, "keypoints": f.keypoints, "scores": f.scores,
            "descriptors": descriptors});
        outln!("{}", serde_json::to_string(&out)?)?;
    } else {
        outln!("{}: {}x{}, {} keypoints ({}-d descriptors)", args.image.display(), f.width, f.height, f.len(), f.dim)?;
    }
    Ok(())
}

pub fn run_match(args: MatchArgs) -> anyhow::Result<()> {
    let mut aliked = extractor(&args.extract)?;
    let fa = extract(&mut aliked, &args.image_a, args.extract.width)?;
    let fb = extract(&mut aliked, &args.image_b, args.extract.width)?;
    let m = match args.matcher {
        Matcher::Lightglue => LightGlue::new(LightGlueOptions::default())?.match_pair(&MatchInput::from(&fa), &MatchInput::from(&fb))?,
        Matcher::Nn => plumb_features::match_nn(&fa.descriptors, &fb.descriptors, fa.dim, &NnOptions::default())?,
    };
    if args.json {
        outln!("{}", serde_json::to_string(&json!({"matches": m.matches, "scores": m.scores}))?)?;
    } else {
        outln!("{} matches between {} and {} keypoints", m.matches.len(), fa.len(), fb.len())?;
    }
    Ok(())
}
