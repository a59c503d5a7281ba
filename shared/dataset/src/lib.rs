//! plumb-dataset: the 7-Scenes style dataset layout every plumb tool reads and writes.
//!
//! A dataset is one folder:
//!
//! ```text
//! frame-XXXXXX.color.png | .jpg   colour image (8-bit RGB)
//! frame-XXXXXX.depth.png          optional, uint16, `depth.units_per_metre` per metre (1000 = mm), 0 = invalid
//! frame-XXXXXX.pose.txt           optional, 4x4 camera-to-world (T_wc), metres, OpenCV axes
//! camera-intrinsics.txt           3x3 K of the colour camera
//! depth-intrinsics.txt            optional 3x3 K of the depth camera, when depth is not registered to colour
//! dataset.toml                    optional: distortion, depth scale, depth-to-colour extrinsic,
//!                                 whose poses the pose files hold, frame rate, timestamps
//! ```
//!
//! Consumers read depth through [`Dataset::load_depth_in_colour`] (depth on the colour image's
//! pixels, whatever depth camera recorded it) and poses through [`Dataset::load_pose`] (always the
//! colour camera's), so the depth camera's intrinsics and offset are handled here only.
//!
//! Depends on plumb-geometry only. [`Dataset::open`] lists frames in order and checks the
//! folder-level files; [`Dataset::validate`] checks every frame's files (sizes, matrices)
//! without decoding pixels, so a builder can refuse bad input before hours of work.

mod error;
mod matrix_text;
mod meta;
mod registration;
mod write;

use std::path::{Path, PathBuf};

use plumb_geometry::{Camera, OpenCvDistortion, Pinhole, Pose};

pub use error::DatasetError;
pub use matrix_text::{read_intrinsics_txt, read_pose_txt};
pub use meta::{CameraSection, DEFAULT_DEPTH_UNITS_PER_METRE, DatasetToml, DepthSection, PoseCamera, PosesSection, pose_to_rows};
pub use registration::register_depth;
pub use write::{write_color_png, write_depth_png, write_intrinsics_txt, write_pose_txt};

/// File name of the colour intrinsics.
pub const COLOR_INTRINSICS_FILE: &str = "camera-intrinsics.txt";
/// File name of the optional depth intrinsics.
pub const DEPTH_INTRINSICS_FILE: &str = "depth-intrinsics.txt";
/// File name of the optional metadata.
pub const DATASET_TOML_FILE: &str = "dataset.toml";

/// One frame of a dataset: its name and the files that exist for it.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The frame's stem, e.g. `frame-000150`; the key used in pose files and reports.
    pub name: String,
    /// The number after `frame-`.
    pub number: u64,
    pub color_path: PathBuf,
    pub depth_path: Option<PathBuf>,
    pub pose_path: Option<PathBuf>,
    /// Timestamp in seconds, from dataset.toml (`timestamps`) or derived from `frame_rate`.
    pub timestamp_s: Option<f64>,
}

/// A metric depth image: metres, row-major, 0.0 where invalid.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub metres: Vec<f32>,
}

impl DepthImage {
    /// Depth at pixel (x, y) in metres, or `None` where invalid or outside.
    pub fn at(&self, x: u32, y: u32) -> Option<f32> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let d = self.metres[(y * self.width + x) as usize];
        (d > 0.0 && d.is_finite()).then_some(d)
    }
}

/// An opened dataset folder.
#[derive(Debug, Clone)]
pub struct Dataset {
    root: PathBuf,
    frames: Vec<Frame>,
    color_camera: Camera,
    /// The depth camera when depth is not registered to colour; `None` means depth pixels
    /// correspond to colour pixels.
    depth_camera: Option<Camera>,
    /// `depth.colour_from_depth` of dataset.toml; `None`: co-located cameras.
    colour_from_depth: Option<Pose>,
    meta: DatasetToml,
    skipped: Vec<SkippedFile>,
}

/// A file of the layout's names that is not a regular file (a FIFO, folder, socket or device),
/// left out of the listing without being opened.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SkippedFile {
    pub path: PathBuf,
    /// "a FIFO", "a directory", ...
    pub kind: &'static str,
}

impl std::fmt::Display for SkippedFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: is {}, not a regular file; skipped", self.path.display(), self.kind)
    }
}

impl Dataset {
    /// Opens a dataset folder: reads intrinsics and dataset.toml, lists frames in order and
    /// reads the size of the first colour image. Per-frame files are checked by [`validate`](Self::validate).
    pub fn open(root: impl AsRef<Path>) -> Result<Self, DatasetError> {
        let root = root.as_ref().to_path_buf();
        let md = std::fs::metadata(&root).map_err(|e| DatasetError::io(&root, e))?;
        if !md.is_dir() {
            return Err(DatasetError::NotADirectory(root));
        }
        let meta = DatasetToml::read_or_default(&root.join(DATASET_TOML_FILE))?;
        let (frames, skipped) = list_frames(&root, &meta)?;
        if frames.is_empty() {
            return Err(DatasetError::NoFrames(root.clone()));
        }
        let (width, height) = common_size(&frames)?;

        let k_path = root.join(COLOR_INTRINSICS_FILE);
        if !error::regular_file(&k_path)? {
            return Err(DatasetError::Missing(k_path));
        }
        let distortion = meta.camera.distortion.map(|d| OpenCvDistortion { k1: d[0], k2: d[1], p1: d[2], p2: d[3], k3: d[4] });
        let color_camera = Camera { width, height, pinhole: read_intrinsics_txt(&k_path)?, distortion: distortion.filter(|d| !d.is_zero()) };
        // Intrinsics of another camera or resolution, or a lens model that folds, give
        // confidently wrong poses: refuse them here, naming the file that says so.
        color_camera.validate().map_err(|source| {
            let path = match source {
                plumb_geometry::CameraError::DistortionOutOfRange { .. }
                | plumb_geometry::CameraError::DistortionNotInvertible { .. }
                | plumb_geometry::CameraError::BadDistortion => root.join(DATASET_TOML_FILE),
                _ => k_path.clone(),
            };
            DatasetError::BadCamera { path, source }
        })?;

        let depth_k_path = root.join(DEPTH_INTRINSICS_FILE);
        let depth_camera = if error::regular_file(&depth_k_path)? {
            let (dw, dh) = match frames.iter().find_map(|f| f.depth_path.as_ref()) {
                Some(p) => image_size(p)?,
                None => (width, height),
            };
            Some(Camera { width: dw, height: dh, pinhole: read_intrinsics_txt(&depth_k_path)?, distortion: None })
        } else {
            None
        };
        // Checked when dataset.toml was read; a failure here cannot happen.
        let colour_from_depth = match &meta.depth.colour_from_depth {
            Some(m) => Some(
                meta::colour_from_depth_pose(m).map_err(|e| DatasetError::malformed(&root.join(DATASET_TOML_FILE), format!("depth.colour_from_depth: {e}")))?,
            ),
            None => None,
        };
        Ok(Self { root, frames, color_camera, depth_camera, colour_from_depth, meta, skipped })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }
    /// Frames in ascending frame number.
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }
    pub fn color_camera(&self) -> &Camera {
        &self.color_camera
    }
    /// The depth camera when depth is not registered to colour.
    pub fn depth_camera(&self) -> Option<&Camera> {
        self.depth_camera.as_ref()
    }
    /// The depth camera's pose in the colour camera's frame (`T_colour_depth`), when
    /// dataset.toml gives one; `None` means the two cameras share their optical centre.
    pub fn colour_from_depth(&self) -> Option<&Pose> {
        self.colour_from_depth.as_ref()
    }
    /// True when depth pixels are not colour pixels (separate intrinsics or an offset), so
    /// [`load_depth_in_colour`](Self::load_depth_in_colour) warps them.
    pub fn depth_needs_registration(&self) -> bool {
        self.depth_camera.is_some() || self.colour_from_depth.is_some()
    }
    pub fn meta(&self) -> &DatasetToml {
        &self.meta
    }
    /// Files named like frames (colour, depth, pose) that are not regular files: left out, never
    /// opened. A caller should say so (a warning); they are not errors.
    pub fn skipped(&self) -> &[SkippedFile] {
        &self.skipped
    }
    /// True when every frame has a pose file (a mapping run or a scored query run).
    pub fn has_poses(&self) -> bool {
        self.frames.iter().all(|f| f.pose_path.is_some())
    }
    /// True when every frame has a depth image.
    pub fn has_depth(&self) -> bool {
        self.frames.iter().all(|f| f.depth_path.is_some())
    }

    /// Checks every frame without decoding pixels: colour sizes equal the colour camera's,
    /// depth sizes equal the depth camera's, pose files parse as rigid transforms.
    /// Returns the first problem, naming the file.
    pub fn validate(&self) -> Result<(), DatasetError> {
        let depth_size = self.depth_camera.map(|c| (c.width, c.height)).unwrap_or((self.color_camera.width, self.color_camera.height));
        for f in &self.frames {
            let size = image_size(&f.color_path)?;
            let expected = (self.color_camera.width, self.color_camera.height);
            if size != expected {
                return Err(DatasetError::SizeMismatch { path: f.color_path.clone(), found: size, expected });
            }
            if let Some(p) = &f.depth_path {
                let size = image_size(p)?;
                if size != depth_size {
                    return Err(DatasetError::SizeMismatch { path: p.clone(), found: size, expected: depth_size });
                }
            }
            if let Some(p) = &f.pose_path {
                read_pose_txt(p)?;
            }
        }
        Ok(())
    }

    /// Decodes a frame's colour image as 8-bit RGB.
    pub fn load_color(&self, frame: &Frame) -> Result<image::RgbImage, DatasetError> {
        let img = image::open(&frame.color_path).map_err(|e| DatasetError::image(&frame.color_path, e))?;
        let rgb = img.into_rgb8();
        let expected = (self.color_camera.width, self.color_camera.height);
        if rgb.dimensions() != expected {
            return Err(DatasetError::SizeMismatch { path: frame.color_path.clone(), found: rgb.dimensions(), expected });
        }
        Ok(rgb)
    }

    /// Decodes a frame's depth image into metres (0 = invalid). `Ok(None)` when the frame has none.
    pub fn load_depth_m(&self, frame: &Frame) -> Result<Option<DepthImage>, DatasetError> {
        let Some(path) = &frame.depth_path else { return Ok(None) };
        let img = image::open(path).map_err(|e| DatasetError::image(path, e))?;
        let image::DynamicImage::ImageLuma16(raw) = img else {
            return Err(DatasetError::Malformed { path: path.clone(), reason: format!("depth must be a 16-bit single-channel PNG, found {:?}", img.color()) });
        };
        let units = self.meta.depth.units_per_metre as f32;
        let max = self.meta.depth.max_range_m.unwrap_or(f64::INFINITY) as f32;
        let metres = raw
            .as_raw()
            .iter()
            .map(|&v| {
                let d = v as f32 / units;
                if d > max { 0.0 } else { d }
            })
            .collect();
        let (width, height) = raw.dimensions();
        Ok(Some(DepthImage { width, height, metres }))
    }

    /// A frame's depth on the colour image's pixels (metres, the colour camera's z, 0 =
    /// invalid), the form every consumer uses: depth from a separate depth camera is
    /// forward-warped with its intrinsics and `depth.colour_from_depth` ([`register_depth`]).
    /// `Ok(None)` when the frame has no depth.
    pub fn load_depth_in_colour(&self, frame: &Frame) -> Result<Option<DepthImage>, DatasetError> {
        let Some(raw) = self.load_depth_m(frame)? else { return Ok(None) };
        if !self.depth_needs_registration() {
            return Ok(Some(raw));
        }
        let depth_k = self.depth_camera.map(|c| c.pinhole).unwrap_or(self.color_camera.pinhole);
        Ok(Some(register_depth(&raw, &depth_k, &self.color_camera, &self.colour_from_depth.unwrap_or_else(Pose::identity))))
    }

    /// Reads a frame's camera-to-world pose of the colour camera. `Ok(None)` when the frame has
    /// none. Pose files of the depth camera (`[poses] camera = "depth"`) are moved to the colour
    /// camera: `T_world_colour = T_world_depth * T_colour_depth^-1`.
    pub fn load_pose(&self, frame: &Frame) -> Result<Option<Pose>, DatasetError> {
        let pose = frame.pose_path.as_deref().map(read_pose_txt).transpose()?;
        Ok(match (self.meta.poses.camera, &self.colour_from_depth) {
            (PoseCamera::Depth, Some(colour_from_depth)) => pose.map(|p| p * colour_from_depth.inverse()),
            _ => pose,
        })
    }
}

/// Pinhole intrinsics of a camera scaled to a new image size (pixel centres at integers).
pub fn scale_pinhole(p: &Pinhole, sx: f64, sy: f64) -> Pinhole {
    Pinhole { fx: p.fx * sx, fy: p.fy * sy, cx: (p.cx + 0.5) * sx - 0.5, cy: (p.cy + 0.5) * sy - 0.5 }
}

/// A path as the file system resolves it (`..` and links followed), also for a file that does
/// not exist yet: its canonical folder joined with its name. `None` when the folder does not
/// exist. Both binaries compare outputs with inputs through it (an output never replaces an input).
pub fn resolve_path(path: &Path) -> Option<PathBuf> {
    if let Ok(p) = path.canonicalize() {
        return Some(p);
    }
    let name = path.file_name()?;
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    parent.canonicalize().ok().map(|p| p.join(name))
}

/// Frames sampled across the run to find the camera's size.
const SIZE_SAMPLES: usize = 15;

/// The image size most of up to [`SIZE_SAMPLES`] frames spread over the run have: one odd
/// frame (the first included) is then the one flagged, not every correct frame. Sampled
/// frames that cannot be read are skipped; when none can be, the first one's error is returned.
fn common_size(frames: &[Frame]) -> Result<(u32, u32), DatasetError> {
    let step = frames.len().div_ceil(SIZE_SAMPLES).max(1);
    let mut counts: Vec<((u32, u32), usize)> = Vec::new();
    let mut first_error = None;
    for f in frames.iter().step_by(step) {
        match image_size(&f.color_path) {
            Ok(size) => match counts.iter_mut().find(|(s, _)| *s == size) {
                Some((_, n)) => *n += 1,
                None => counts.push((size, 1)),
            },
            Err(e) => {
                first_error.get_or_insert(e);
            }
        }
    }
    // Ties keep the earliest size seen.
    let best = counts.iter().enumerate().max_by_key(|(i, (_, n))| (*n, std::cmp::Reverse(*i))).map(|(_, (s, _))| *s);
    match (best, first_error) {
        (Some(size), _) => Ok(size),
        (None, Some(e)) => Err(e),
        (None, None) => Err(DatasetError::NoFrames(frames[0].color_path.parent().map(Path::to_path_buf).unwrap_or_default())),
    }
}

fn image_size(path: &Path) -> Result<(u32, u32), DatasetError> {
    image::ImageReader::open(path)
        .map_err(|e| DatasetError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| DatasetError::io(path, e))?
        .into_dimensions()
        .map_err(|e| DatasetError::image(path, e))
}

/// Lists `frame-<digits>.color.{png,jpg,jpeg}` in ascending number and attaches the other files.
/// Files that are not regular (FIFOs, folders, sockets, devices) are never opened: they are
/// left out and returned in the second list.
fn list_frames(root: &Path, meta: &DatasetToml) -> Result<(Vec<Frame>, Vec<SkippedFile>), DatasetError> {
    let mut frames = Vec::new();
    let mut skipped = Vec::new();
    // Some(path) for a regular file, None when absent or not regular (then flagged).
    let regular = |path: PathBuf, skipped: &mut Vec<SkippedFile>| match std::fs::metadata(&path) {
        Ok(md) if md.is_file() => Some(path),
        Ok(md) => {
            skipped.push(SkippedFile { path, kind: error::kind_of(&md.file_type()) });
            None
        }
        Err(_) => None,
    };
    let entries = std::fs::read_dir(root).map_err(|e| DatasetError::io(root, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| DatasetError::io(root, e))?;
        let file_name = entry.file_name();
        let Some(file_name) = file_name.to_str() else { continue };
        let Some((stem, ext)) = file_name.rsplit_once(".color.") else { continue };
        if !matches!(ext.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg") {
            continue;
        }
        let Some(digits) = stem.strip_prefix("frame-") else { continue };
        let number: u64 = digits
            .parse()
            .map_err(|_| DatasetError::Malformed { path: entry.path(), reason: "frame number after `frame-` is not a decimal integer".into() })?;
        let Some(color_path) = regular(entry.path(), &mut skipped) else { continue };
        frames.push(Frame {
            name: stem.to_string(),
            number,
            color_path,
            depth_path: regular(root.join(format!("{stem}.depth.png")), &mut skipped),
            pose_path: regular(root.join(format!("{stem}.pose.txt")), &mut skipped),
            timestamp_s: None,
        });
    }
    skipped.sort_by(|a, b| a.path.cmp(&b.path));
    frames.sort_by(|a, b| a.number.cmp(&b.number).then_with(|| a.name.cmp(&b.name)));
    if let Some(w) = frames.windows(2).find(|w| w[0].number == w[1].number) {
        return Err(DatasetError::Malformed { path: w[1].color_path.clone(), reason: format!("frame number {} appears twice (png and jpg?)", w[1].number) });
    }
    meta.assign_timestamps(root, &mut frames)?;
    Ok((frames, skipped))
}

#[cfg(test)]
mod tests;
