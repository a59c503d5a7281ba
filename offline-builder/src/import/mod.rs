//! Importers: other tools' capture folders into the plumb dataset layout
//! (`plumb-build import`). Each reader parses its format into a [`Source`] (camera, frames with
//! camera-to-world OpenCV poses); [`write_dataset`] copies the images and writes the layout
//! with plumb-dataset's writers, then opens and validates the result.
//!
//! Malformed input is an [`ImportError`] naming the file and, for text formats, the line.

pub mod colmap;
pub mod nerfstudio;
pub mod seven_scenes;
pub mod tum;

use std::path::{Path, PathBuf};

use anyhow::Context;
use indicatif::ProgressBar;
use plumb_dataset::{Dataset, DatasetToml};
use plumb_geometry::{Camera, OpenCvDistortion, Pinhole, Pose};

/// Malformed input: `path:line: what`, or `path: what` where no line applies.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportError {
    pub path: PathBuf,
    /// 1-based line number in a text file.
    pub line: Option<usize>,
    pub what: String,
}

impl ImportError {
    pub fn at(path: &Path, line: usize, what: impl Into<String>) -> Self {
        Self { path: path.to_path_buf(), line: Some(line), what: what.into() }
    }
    pub fn file(path: &Path, what: impl Into<String>) -> Self {
        Self { path: path.to_path_buf(), line: None, what: what.into() }
    }
    pub(crate) fn io(path: &Path, e: std::io::Error) -> Self {
        if e.kind() == std::io::ErrorKind::NotFound { Self::file(path, "missing") } else { Self::file(path, e.to_string()) }
    }
}

impl std::fmt::Display for ImportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.line {
            Some(line) => write!(f, "{}:{line}: {}", self.path.display(), self.what),
            None => write!(f, "{}: {}", self.path.display(), self.what),
        }
    }
}

impl std::error::Error for ImportError {}

/// One frame to write: source files and what the format says about it.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceFrame {
    pub color: PathBuf,
    pub depth: Option<PathBuf>,
    /// Camera-to-world, metres, OpenCV camera axes (x right, y down, z forward).
    pub pose: Option<Pose>,
    pub timestamp_s: Option<f64>,
}

/// A parsed capture, ready to be written in the dataset layout.
#[derive(Debug, Clone, PartialEq)]
pub struct Source {
    /// The folder read (an output inside it or above it is refused).
    pub root: PathBuf,
    /// Colour camera, plumb's convention (pixel centres at integer coordinates).
    pub pinhole: Pinhole,
    /// OpenCV `[k1, k2, p1, p2, k3]`, or `None` for a pinhole camera.
    pub distortion: Option<[f64; 5]>,
    /// Depth PNG units per metre when the frames have depth.
    pub depth_units_per_metre: Option<f64>,
    pub frames: Vec<SourceFrame>,
    /// Lines for the user (frames skipped and why); printed, not errors.
    pub notes: Vec<String>,
    /// Where the intrinsics came from, for messages (`--intrinsics`, a file).
    pub camera_from: String,
    /// dataset.toml `description`.
    pub description: String,
}

/// What [`write_dataset`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    pub frames: usize,
    pub with_depth: usize,
    pub with_pose: usize,
    pub width: u32,
    pub height: u32,
}

/// Intrinsics given on the command line: `fx,fy,cx,cy` or `fx,fy,cx,cy,k1,k2,p1,p2,k3`.
pub fn parse_intrinsics(s: &str) -> Result<(Pinhole, Option<[f64; 5]>), String> {
    let v: Vec<f64> = s.split(',').map(|t| t.trim().parse::<f64>().map_err(|_| format!("`{t}` is not a number"))).collect::<Result<_, _>>()?;
    if v.iter().any(|x| !x.is_finite()) {
        return Err("intrinsics must be finite".into());
    }
    match v.len() {
        4 => Ok((Pinhole { fx: v[0], fy: v[1], cx: v[2], cy: v[3] }, None)),
        9 => Ok((Pinhole { fx: v[0], fy: v[1], cx: v[2], cy: v[3] }, Some([v[4], v[5], v[6], v[7], v[8]]))),
        n => Err(format!("expected fx,fy,cx,cy or fx,fy,cx,cy,k1,k2,p1,p2,k3 (4 or 9 numbers), found {n}")),
    }
}

/// Makes `out` an empty folder: refuses a non-empty one unless `force`, and never removes a
/// folder that is `src` or holds it.
pub fn prepare_out(out: &Path, src: &Path, force: bool) -> anyhow::Result<()> {
    let out_r = plumb_dataset::resolve_path(out).unwrap_or_else(|| out.to_path_buf());
    if let Some(src_r) = plumb_dataset::resolve_path(src)
        && src_r.starts_with(&out_r)
    {
        anyhow::bail!("{}: is the source folder or holds it; choose another --out", out.display());
    }
    match std::fs::metadata(out) {
        Ok(md) if !md.is_dir() => anyhow::bail!("{}: exists and is not a folder", out.display()),
        Ok(_) => {
            let non_empty = std::fs::read_dir(out).with_context(|| format!("{}", out.display()))?.next().is_some();
            if non_empty {
                if !force {
                    anyhow::bail!("{}: exists and is not empty (--force replaces it)", out.display());
                }
                std::fs::remove_dir_all(out).with_context(|| format!("{}: cannot remove", out.display()))?;
            }
        }
        Err(_) => {}
    }
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))
}

/// The lower-case extension of a path ("" when none).
fn extension(path: &Path) -> String {
    path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase()
}

/// Copies a colour image as `<stem>.color.png|jpg`; other formats are re-encoded as PNG.
fn copy_color(src: &Path, dir: &Path, stem: &str) -> anyhow::Result<()> {
    match extension(src).as_str() {
        "png" => copy(src, &dir.join(format!("{stem}.color.png"))),
        "jpg" | "jpeg" => copy(src, &dir.join(format!("{stem}.color.jpg"))),
        _ => {
            let img = image::open(src).with_context(|| format!("{}: cannot decode image", src.display()))?;
            plumb_dataset::write_color_png(&dir.join(format!("{stem}.color.png")), &img.into_rgb8())?;
            Ok(())
        }
    }
}

fn copy(src: &Path, dst: &Path) -> anyhow::Result<()> {
    std::fs::copy(src, dst).map(drop).map_err(|e| anyhow::Error::new(ImportError::io(src, e))).with_context(|| format!("copying to {}", dst.display()))
}

/// Refuses a depth PNG that is not 16-bit single-channel (plumb's depth), reading only its header.
fn check_depth_png(path: &Path) -> anyhow::Result<()> {
    use image::ImageDecoder;
    let decoder = image::ImageReader::open(path)
        .map_err(|e| ImportError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| ImportError::io(path, e))?
        .into_decoder()
        .map_err(|e| ImportError::file(path, format!("cannot read image: {e}")))?;
    match decoder.color_type() {
        image::ColorType::L16 => Ok(()),
        c => Err(ImportError::file(path, format!("depth must be a 16-bit single-channel PNG, found {c:?}")).into()),
    }
}

fn image_size(path: &Path) -> anyhow::Result<(u32, u32)> {
    image::ImageReader::open(path)
        .map_err(|e| ImportError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| ImportError::io(path, e))?
        .into_dimensions()
        .map_err(|e| ImportError::file(path, format!("cannot read image size: {e}")).into())
}

/// Writes `src` as a dataset in `out` (made empty by [`prepare_out`] first): frames renumbered
/// `frame-000000...` in order, intrinsics, poses, timestamps (`timestamps.txt`) and dataset.toml;
/// then opens and validates the result.
pub fn write_dataset(src: &Source, out: &Path, force: bool, bar: &ProgressBar) -> anyhow::Result<Summary> {
    if src.frames.is_empty() {
        anyhow::bail!("{}: no frames to import{}", src.root.display(), src.notes.iter().map(|n| format!("; {n}")).collect::<String>());
    }
    let (width, height) = image_size(&src.frames[0].color)?;
    // Intrinsics that do not fit the images are refused before anything is written.
    let distortion = src.distortion.map(|d| OpenCvDistortion { k1: d[0], k2: d[1], p1: d[2], p2: d[3], k3: d[4] }).filter(|d| !d.is_zero());
    Camera { width, height, pinhole: src.pinhole, distortion }
        .validate()
        .with_context(|| format!("{}: the camera ({}) does not fit its {width}x{height} images", src.root.display(), src.camera_from))?;
    // Depth that plumb cannot read is refused before anything is written (headers only).
    for d in src.frames.iter().filter_map(|f| f.depth.as_deref()) {
        if extension(d) != "png" {
            anyhow::bail!("{}: depth must be a 16-bit single-channel PNG", d.display());
        }
        check_depth_png(d)?;
    }
    prepare_out(out, &src.root, force)?;
    bar.set_length(src.frames.len() as u64);
    let mut stamps = String::new();
    for (i, f) in src.frames.iter().enumerate() {
        let stem = format!("frame-{i:06}");
        copy_color(&f.color, out, &stem)?;
        if let Some(d) = &f.depth {
            copy(d, &out.join(format!("{stem}.depth.png")))?;
        }
        if let Some(p) = &f.pose {
            plumb_dataset::write_pose_txt(&out.join(format!("{stem}.pose.txt")), p)?;
        }
        if let Some(t) = f.timestamp_s {
            stamps.push_str(&format!("{stem} {t}\n"));
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    plumb_dataset::write_intrinsics_txt(&out.join(plumb_dataset::COLOR_INTRINSICS_FILE), &src.pinhole)?;
    let with_depth = src.frames.iter().filter(|f| f.depth.is_some()).count();
    if let Some(d) = src.frames.iter().find_map(|f| f.depth.as_ref()) {
        let (dw, dh) = image_size(d)?;
        if (dw, dh) != (width, height) {
            // Depth of another resolution, registered to colour: the colour camera scaled.
            let k = plumb_dataset::scale_pinhole(&src.pinhole, dw as f64 / width as f64, dh as f64 / height as f64);
            plumb_dataset::write_intrinsics_txt(&out.join(plumb_dataset::DEPTH_INTRINSICS_FILE), &k)?;
        }
    }
    let mut meta = DatasetToml { description: Some(src.description.clone()), ..Default::default() };
    meta.camera.distortion = src.distortion.filter(|d| d.iter().any(|c| *c != 0.0));
    if with_depth > 0 {
        meta.depth.units_per_metre = src.depth_units_per_metre.unwrap_or(plumb_dataset::DEFAULT_DEPTH_UNITS_PER_METRE);
    }
    if src.frames.iter().all(|f| f.timestamp_s.is_some()) {
        let path = out.join("timestamps.txt");
        std::fs::write(&path, stamps).with_context(|| format!("{}: cannot write", path.display()))?;
        meta.timestamps = Some("timestamps.txt".into());
    }
    meta.write(out)?;
    let ds = Dataset::open(out).with_context(|| format!("the imported dataset {} does not open", out.display()))?;
    ds.validate().with_context(|| format!("the imported dataset {} does not validate", out.display()))?;
    Ok(Summary { frames: src.frames.len(), with_depth, with_pose: src.frames.iter().filter(|f| f.pose.is_some()).count(), width, height })
}

/// Whitespace-separated fields of a text line without its `#` comment; `None` for a blank line.
pub(crate) fn fields(line: &str) -> Option<Vec<&str>> {
    let line = line.split('#').next().unwrap_or("").trim();
    (!line.is_empty()).then(|| line.split_whitespace().collect())
}

/// Parses a finite number of a text file's field.
pub(crate) fn number(path: &Path, line: usize, token: &str, what: &str) -> Result<f64, ImportError> {
    token.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| ImportError::at(path, line, format!("{what} `{token}` is not a finite number")))
}

/// Reads a text file, naming it in the error.
pub(crate) fn read_text(path: &Path) -> Result<String, ImportError> {
    std::fs::read_to_string(path).map_err(|e| ImportError::io(path, e))
}

/// Inclusive frame-number ranges, `150-164,185-199` or single numbers (`7`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameRanges(pub Vec<(u64, u64)>);

impl FrameRanges {
    pub fn contains(&self, n: u64) -> bool {
        self.0.iter().any(|&(a, b)| (a..=b).contains(&n))
    }
}

impl std::str::FromStr for FrameRanges {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = |part: &str| format!("`{part}` is not a frame number or range a-b (a <= b), e.g. 150-164,185-199");
        let mut ranges = Vec::new();
        for part in s.split(',').map(str::trim) {
            let (a, b) = part.split_once('-').unwrap_or((part, part));
            let (a, b) = (a.trim().parse::<u64>().map_err(|_| bad(part))?, b.trim().parse::<u64>().map_err(|_| bad(part))?);
            if a > b {
                return Err(bad(part));
            }
            ranges.push((a, b));
        }
        Ok(FrameRanges(ranges))
    }
}

#[cfg(test)]
mod frame_range_tests {
    use super::FrameRanges;

    #[test]
    fn ranges_parse_inclusive_and_refuse_nonsense() {
        let r: FrameRanges = "150-164, 185-199,7".parse().unwrap();
        assert!(r.contains(150) && r.contains(164) && r.contains(7) && r.contains(199));
        assert!(!r.contains(165) && !r.contains(184) && !r.contains(200));
        for bad in ["", "a-b", "5-3", "1-2-3", "-4"] {
            assert!(bad.parse::<FrameRanges>().is_err(), "{bad}");
        }
    }
}
