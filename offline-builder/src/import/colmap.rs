//! COLMAP sparse models: `sparse/0/{cameras,images}.{txt,bin}` and `images/`.
//!
//! Image poses are world-to-camera (`qw qx qy qz tx ty tz`, OpenCV camera axes) and are
//! inverted to camera-to-world. Camera models SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL,
//! OPENCV (and FULL_OPENCV with k4..k6 zero) map onto plumb's pinhole + OpenCV distortion;
//! others are refused by name. COLMAP puts pixel centres at half-integers, so `cx` and `cy`
//! move by -0.5. All images must share one camera. `points3D` is not needed for the dataset
//! layout and is not read. Frames are written in image-name order; no depth.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use plumb_geometry::{Pinhole, Pose};

use super::{ImportError, Source, SourceFrame, fields, number, read_text};

/// A camera as COLMAP stores it.
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapCamera {
    pub model: String,
    pub width: u64,
    pub height: u64,
    pub params: Vec<f64>,
    /// Where it was read, for messages: line in a .txt file, 0 for .bin.
    pub line: usize,
}

/// A registered image as COLMAP stores it.
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapImage {
    pub id: u32,
    /// World-to-camera rotation `qw qx qy qz` and translation.
    pub qvec: [f64; 4],
    pub tvec: [f64; 3],
    pub camera_id: u32,
    pub name: String,
    pub line: usize,
}

/// Model names by COLMAP's model id and their parameter counts.
const MODELS: [(&str, usize); 11] = [
    ("SIMPLE_PINHOLE", 3),
    ("PINHOLE", 4),
    ("SIMPLE_RADIAL", 4),
    ("RADIAL", 5),
    ("OPENCV", 8),
    ("OPENCV_FISHEYE", 8),
    ("FULL_OPENCV", 12),
    ("FOV", 5),
    ("SIMPLE_RADIAL_FISHEYE", 4),
    ("RADIAL_FISHEYE", 5),
    ("THIN_PRISM_FISHEYE", 12),
];

/// Reads a COLMAP project folder (`images/` and `sparse/0/`, or `sparse/`, or the model files in SRC).
pub fn read(src: &Path) -> Result<Source, ImportError> {
    let model = [src.join("sparse").join("0"), src.join("sparse"), src.to_path_buf()]
        .into_iter()
        .find(|d| ["cameras.bin", "cameras.txt"].iter().any(|f| d.join(f).is_file()))
        .ok_or_else(|| ImportError::file(src, "no COLMAP model: expected sparse/0/cameras.bin|txt and images.bin|txt"))?;
    let (cameras, images, cam_path, img_path) = if model.join("cameras.bin").is_file() {
        let (c, i) = (model.join("cameras.bin"), model.join("images.bin"));
        (read_cameras_bin(&c)?, read_images_bin(&i)?, c, i)
    } else {
        let (c, i) = (model.join("cameras.txt"), model.join("images.txt"));
        (read_cameras_txt(&c)?, read_images_txt(&i)?, c, i)
    };
    let image_dir = if src.join("images").is_dir() { src.join("images") } else { src.to_path_buf() };
    let mut images = images;
    images.sort_by(|a, b| a.name.cmp(&b.name));
    let first = images.first().ok_or_else(|| ImportError::file(&img_path, "no registered images"))?;
    let cam_of = |im: &ColmapImage| {
        cameras.get(&im.camera_id).ok_or_else(|| {
            ImportError::at(&img_path, im.line, format!("image {} names camera {} that {} does not hold", im.name, im.camera_id, cam_path.display()))
        })
    };
    let cam = cam_of(first)?;
    let (pinhole, distortion) = to_plumb(cam).map_err(|what| ImportError { what, ..at(&cam_path, cam.line) })?;
    let mut frames = Vec::new();
    for im in &images {
        let c = cam_of(im)?;
        if (c.model.as_str(), c.width, c.height, &c.params) != (cam.model.as_str(), cam.width, cam.height, &cam.params) {
            return Err(ImportError::at(
                &img_path,
                im.line,
                format!("image {} uses camera {} and {} another camera: plumb's dataset holds one camera", im.name, im.camera_id, first.name),
            ));
        }
        let color: PathBuf = image_dir.join(&im.name);
        if !color.is_file() {
            return Err(ImportError { what: format!("image {}: {} is missing", im.name, color.display()), ..at(&img_path, im.line) });
        }
        frames.push(SourceFrame {
            color,
            depth: None,
            pose: Some(camera_to_world(im).map_err(|what| ImportError { what, ..at(&img_path, im.line) })?),
            timestamp_s: None,
        });
    }
    let size = super::image_size(&frames[0].color).map_err(|e| ImportError::file(&frames[0].color, e.to_string()))?;
    if (size.0 as u64, size.1 as u64) != (cam.width, cam.height) {
        let what = format!("camera is {}x{} but {} is {}x{}", cam.width, cam.height, frames[0].color.display(), size.0, size.1);
        return Err(ImportError { what, ..at(&cam_path, cam.line) });
    }
    Ok(Source {
        root: src.to_path_buf(),
        pinhole,
        distortion,
        depth_units_per_metre: None,
        frames,
        notes: Vec::new(),
        camera_from: cam_path.display().to_string(),
        description: format!("imported from COLMAP {}", model.display()),
    })
}

fn at(path: &Path, line: usize) -> ImportError {
    if line > 0 { ImportError::at(path, line, "") } else { ImportError::file(path, "") }
}

/// The camera-to-world pose of an image (COLMAP stores world-to-camera).
pub fn camera_to_world(im: &ColmapImage) -> Result<Pose, String> {
    let [w, x, y, z] = im.qvec;
    let q = Quaternion::new(w, x, y, z);
    if !q.norm().is_finite() || q.norm() < 1e-12 || im.tvec.iter().any(|v| !v.is_finite()) {
        return Err(format!("image {}: not a rotation (zero or non-finite quaternion)", im.name));
    }
    let t_cw = Isometry3::from_parts(Translation3::new(im.tvec[0], im.tvec[1], im.tvec[2]), UnitQuaternion::from_quaternion(q));
    Ok(t_cw.inverse())
}

/// plumb's pinhole (pixel centres at integers) and distortion of a COLMAP camera.
pub fn to_plumb(c: &ColmapCamera) -> Result<(Pinhole, Option<[f64; 5]>), String> {
    let p = &c.params;
    let k = |fx: f64, fy: f64, cx: f64, cy: f64| Pinhole { fx, fy, cx: cx - 0.5, cy: cy - 0.5 };
    let (pinhole, d) = match c.model.as_str() {
        "SIMPLE_PINHOLE" => (k(p[0], p[0], p[1], p[2]), [0.0; 5]),
        "PINHOLE" => (k(p[0], p[1], p[2], p[3]), [0.0; 5]),
        "SIMPLE_RADIAL" => (k(p[0], p[0], p[1], p[2]), [p[3], 0.0, 0.0, 0.0, 0.0]),
        "RADIAL" => (k(p[0], p[0], p[1], p[2]), [p[3], p[4], 0.0, 0.0, 0.0]),
        "OPENCV" => (k(p[0], p[1], p[2], p[3]), [p[4], p[5], p[6], p[7], 0.0]),
        "FULL_OPENCV" if p[9..12].iter().all(|v| *v == 0.0) => (k(p[0], p[1], p[2], p[3]), [p[4], p[5], p[6], p[7], p[8]]),
        m => {
            return Err(format!(
                "camera model {m} is not supported: plumb's camera is pinhole with OpenCV k1 k2 p1 p2 k3 distortion (undistort with `colmap image_undistorter` first)"
            ));
        }
    };
    Ok((pinhole, d.iter().any(|v| *v != 0.0).then_some(d)))
}

/// `CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]` lines.
pub fn read_cameras_txt(path: &Path) -> Result<BTreeMap<u32, ColmapCamera>, ImportError> {
    let text = read_text(path)?;
    let mut out = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let n = i + 1;
        let Some(f) = fields(line) else { continue };
        if f.len() < 4 {
            return Err(ImportError::at(path, n, "expected `CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]`"));
        }
        let id: u32 = f[0].parse().map_err(|_| ImportError::at(path, n, format!("camera id `{}` is not an integer", f[0])))?;
        let model = f[1].to_string();
        let count =
            MODELS.iter().find(|(m, _)| *m == model).map(|(_, c)| *c).ok_or_else(|| ImportError::at(path, n, format!("unknown camera model {model}")))?;
        let dim = |t: &str| t.parse::<u64>().map_err(|_| ImportError::at(path, n, format!("size `{t}` is not an integer")));
        let (width, height) = (dim(f[2])?, dim(f[3])?);
        let params = f[4..].iter().map(|t| number(path, n, t, "parameter")).collect::<Result<Vec<_>, _>>()?;
        if params.len() != count {
            return Err(ImportError::at(path, n, format!("{model} has {count} parameters, found {}", params.len())));
        }
        if out.insert(id, ColmapCamera { model, width, height, params, line: n }).is_some() {
            return Err(ImportError::at(path, n, format!("camera id {id} appears twice")));
        }
    }
    Ok(out)
}

/// Pairs of lines: `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`, then the (possibly empty) points line.
pub fn read_images_txt(path: &Path) -> Result<Vec<ColmapImage>, ImportError> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    let mut lines = text.lines().enumerate();
    while let Some((i, line)) = lines.next() {
        let n = i + 1;
        if line.trim_start().starts_with('#') || line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() < 10 {
            return Err(ImportError::at(path, n, format!("expected `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`, found {} fields", f.len())));
        }
        let int = |t: &str, what: &str| t.parse::<u32>().map_err(|_| ImportError::at(path, n, format!("{what} `{t}` is not an integer")));
        let v = f[1..8].iter().map(|t| number(path, n, t, "pose value")).collect::<Result<Vec<_>, _>>()?;
        // The name is the rest of the line (it may hold spaces).
        let name = line.split_whitespace().skip(9).collect::<Vec<_>>().join(" ");
        out.push(ColmapImage {
            id: int(f[0], "image id")?,
            qvec: [v[0], v[1], v[2], v[3]],
            tvec: [v[4], v[5], v[6]],
            camera_id: int(f[8], "camera id")?,
            name,
            line: n,
        });
        // The 2D points line (empty for an image without points).
        lines.next();
    }
    Ok(out)
}

/// Little-endian reader over a .bin file that names the byte offset in errors.
struct Bin<'a> {
    path: &'a Path,
    data: Vec<u8>,
    pos: usize,
}

impl<'a> Bin<'a> {
    fn open(path: &'a Path) -> Result<Self, ImportError> {
        Ok(Self { path, data: std::fs::read(path).map_err(|e| ImportError::io(path, e))?, pos: 0 })
    }
    fn take(&mut self, n: usize, what: &str) -> Result<&[u8], ImportError> {
        if self.data.len() - self.pos < n {
            return Err(ImportError::file(self.path, format!("byte {}: file ends inside {what}", self.pos)));
        }
        self.pos += n;
        Ok(&self.data[self.pos - n..self.pos])
    }
    fn u64(&mut self, what: &str) -> Result<u64, ImportError> {
        Ok(u64::from_le_bytes(self.take(8, what)?.try_into().expect("8 bytes")))
    }
    fn i32(&mut self, what: &str) -> Result<i32, ImportError> {
        Ok(i32::from_le_bytes(self.take(4, what)?.try_into().expect("4 bytes")))
    }
    fn f64(&mut self, what: &str) -> Result<f64, ImportError> {
        let at = self.pos;
        let v = f64::from_le_bytes(self.take(8, what)?.try_into().expect("8 bytes"));
        if !v.is_finite() {
            return Err(ImportError::file(self.path, format!("byte {at}: {what} is not finite")));
        }
        Ok(v)
    }
    fn err(&self, at: usize, what: impl std::fmt::Display) -> ImportError {
        ImportError::file(self.path, format!("byte {at}: {what}"))
    }
    /// A count that cannot exceed what the rest of the file holds at `min_bytes` each.
    fn count(&mut self, what: &str, min_bytes: usize) -> Result<usize, ImportError> {
        let at = self.pos;
        let n = self.u64(what)?;
        if n > ((self.data.len() - self.pos) / min_bytes.max(1)) as u64 {
            return Err(self.err(at, format!("{what} {n} is more than the file holds")));
        }
        Ok(n as usize)
    }
}

/// cameras.bin: u64 count, then per camera i32 id, i32 model id, u64 width, u64 height, f64 params[].
pub fn read_cameras_bin(path: &Path) -> Result<BTreeMap<u32, ColmapCamera>, ImportError> {
    let mut b = Bin::open(path)?;
    let n = b.count("camera count", 24)?;
    let mut out = BTreeMap::new();
    for _ in 0..n {
        let at = b.pos;
        let id = b.i32("camera id")?;
        let model_id = b.i32("model id")?;
        let (model, count) =
            usize::try_from(model_id).ok().and_then(|m| MODELS.get(m)).ok_or_else(|| b.err(at, format!("unknown camera model id {model_id}")))?;
        let (width, height) = (b.u64("width")?, b.u64("height")?);
        let params = (0..*count).map(|_| b.f64("camera parameter")).collect::<Result<Vec<_>, _>>()?;
        let id = u32::try_from(id).map_err(|_| b.err(at, format!("negative camera id {id}")))?;
        if out.insert(id, ColmapCamera { model: model.to_string(), width, height, params, line: 0 }).is_some() {
            return Err(b.err(at, format!("camera id {id} appears twice")));
        }
    }
    Ok(out)
}

/// images.bin: u64 count, then per image i32 id, f64 qw qx qy qz, f64 tx ty tz, i32 camera id,
/// NUL-terminated name, u64 point count, (f64 x, f64 y, i64 point3D id) per point.
pub fn read_images_bin(path: &Path) -> Result<Vec<ColmapImage>, ImportError> {
    let mut b = Bin::open(path)?;
    let n = b.count("image count", 73)?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let at = b.pos;
        let id = b.i32("image id")?;
        let mut v = [0.0; 7];
        for x in &mut v {
            *x = b.f64("image pose")?;
        }
        let camera_id = b.i32("camera id")?;
        let rest = &b.data[b.pos..];
        let end = rest.iter().position(|c| *c == 0).ok_or_else(|| b.err(b.pos, "image name without a terminating NUL"))?;
        let name = String::from_utf8(rest[..end].to_vec()).map_err(|_| b.err(b.pos, "image name is not UTF-8"))?;
        b.pos += end + 1;
        let points = b.count("2D point count", 24)?;
        b.take(points * 24, "2D points")?;
        let id = u32::try_from(id).map_err(|_| b.err(at, format!("negative image id {id}")))?;
        let camera_id = u32::try_from(camera_id).map_err(|_| b.err(at, format!("negative camera id {camera_id}")))?;
        out.push(ColmapImage { id, qvec: [v[0], v[1], v[2], v[3]], tvec: [v[4], v[5], v[6]], camera_id, name, line: 0 });
    }
    if b.pos != b.data.len() {
        return Err(b.err(b.pos, format!("{} bytes after the last image", b.data.len() - b.pos)));
    }
    Ok(out)
}
