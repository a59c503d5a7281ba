//! nerfstudio captures: `transforms.json` (`fl_x fl_y cx cy w h`, optional `k1 k2 k3 p1 p2`,
//! at the top level or per frame; `frames[].file_path`, `frames[].transform_matrix`,
//! optional `frames[].depth_file_path`) and the images it names.
//!
//! `transform_matrix` is camera-to-world with OpenGL/Blender camera axes (x right, y up, z
//! backwards): the y and z camera axes are flipped for OpenCV. nerfstudio (like COLMAP) puts
//! pixel centres at half-integers, so `cx` and `cy` move by -0.5. Depth PNGs are taken as
//! millimetres (nerfstudio's default `depth_unit_scale_factor` 1e-3). Blender-style files
//! (`camera_angle_x`, image paths without `.png`) are read too.

use std::path::Path;

use nalgebra::Matrix4;
use plumb_geometry::{Pinhole, pose::pose_from_matrix};
use serde::Deserialize;

use super::{ImportError, Source, SourceFrame, read_text};

/// Intrinsics fields, at the top level or per frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
struct Intrinsics {
    fl_x: Option<f64>,
    fl_y: Option<f64>,
    cx: Option<f64>,
    cy: Option<f64>,
    w: Option<u32>,
    h: Option<u32>,
    k1: Option<f64>,
    k2: Option<f64>,
    k3: Option<f64>,
    k4: Option<f64>,
    p1: Option<f64>,
    p2: Option<f64>,
}

impl Intrinsics {
    /// Per-frame fields over the top level's.
    fn over(self, top: &Self) -> Self {
        Self {
            fl_x: self.fl_x.or(top.fl_x),
            fl_y: self.fl_y.or(top.fl_y),
            cx: self.cx.or(top.cx),
            cy: self.cy.or(top.cy),
            w: self.w.or(top.w),
            h: self.h.or(top.h),
            k1: self.k1.or(top.k1),
            k2: self.k2.or(top.k2),
            k3: self.k3.or(top.k3),
            k4: self.k4.or(top.k4),
            p1: self.p1.or(top.p1),
            p2: self.p2.or(top.p2),
        }
    }
}

#[derive(Debug, Deserialize)]
struct Transforms {
    camera_model: Option<String>,
    /// NeRF/Blender synthetic captures give the horizontal field of view instead of `fl_x`.
    camera_angle_x: Option<f64>,
    #[serde(flatten)]
    intrinsics: Intrinsics,
    frames: Vec<FrameJson>,
}

#[derive(Debug, Deserialize)]
struct FrameJson {
    file_path: String,
    transform_matrix: Vec<[f64; 4]>,
    depth_file_path: Option<String>,
    #[serde(flatten)]
    intrinsics: Intrinsics,
}

/// Reads `src/transforms.json` (or `src` itself when it is the JSON file).
pub fn read(src: &Path) -> Result<Source, ImportError> {
    let (root, path) = if src.is_file() {
        (src.parent().unwrap_or(Path::new(".")).to_path_buf(), src.to_path_buf())
    } else {
        (src.to_path_buf(), src.join("transforms.json"))
    };
    let text = read_text(&path)?;
    let t: Transforms = serde_json::from_str(&text).map_err(|e| ImportError::at(&path, e.line(), strip_position(&e.to_string())))?;
    if let Some(m) = t.camera_model.as_deref().filter(|m| !matches!(*m, "OPENCV" | "PINHOLE")) {
        let line = line_of(&text, "camera_model", 0);
        return Err(ImportError::at(
            &path,
            line,
            format!("camera_model {m} is not supported: plumb's camera is pinhole with OpenCV k1 k2 p1 p2 k3 distortion"),
        ));
    }
    if t.frames.is_empty() {
        return Err(ImportError::file(&path, "no frames"));
    }
    let mut first: Option<Intrinsics> = None;
    let mut frames = Vec::new();
    let mut search_from = 0;
    for (i, f) in t.frames.iter().enumerate() {
        let line = line_of(&text, &f.file_path, search_from);
        search_from = text.lines().take(line).map(|l| l.len() + 1).sum();
        let k = f.intrinsics.over(&t.intrinsics);
        match &first {
            None => first = Some(k),
            Some(k0) if *k0 != k => {
                return Err(ImportError::at(
                    &path,
                    line,
                    format!("frames[{i}] ({}): intrinsics differ from frames[0]'s; plumb's dataset holds one camera", f.file_path),
                ));
            }
            Some(_) => {}
        }
        let rows = &f.transform_matrix;
        if !matches!(rows.len(), 3 | 4) {
            return Err(ImportError::at(&path, line, format!("frames[{i}] ({}): transform_matrix has {} rows, expected 4 (or 3)", f.file_path, rows.len())));
        }
        let m = Matrix4::from_fn(|r, c| rows.get(r).map_or(if c == 3 { 1.0 } else { 0.0 }, |row| row[c]))
            * Matrix4::from_diagonal(&nalgebra::Vector4::new(1.0, -1.0, -1.0, 1.0));
        let pose = pose_from_matrix(&m).map_err(|e| ImportError::at(&path, line, format!("frames[{i}] ({}): transform_matrix: {e}", f.file_path)))?;
        let file = |rel: &str, what: &str| {
            let p = root.join(rel);
            // Blender-style captures name images without the extension.
            let png = root.join(format!("{rel}.png"));
            if p.is_file() {
                Ok(p)
            } else if p.extension().is_none() && png.is_file() {
                Ok(png)
            } else {
                Err(ImportError::at(&path, line, format!("frames[{i}]: {what} {} is missing", p.display())))
            }
        };
        frames.push(SourceFrame {
            color: file(&f.file_path, "image")?,
            depth: f.depth_file_path.as_deref().map(|d| file(d, "depth image")).transpose()?,
            pose: Some(pose),
            timestamp_s: None,
        });
    }
    let mut k = first.expect("at least one frame");
    if let (None, Some(angle)) = (k.fl_x, t.camera_angle_x) {
        // NeRF/Blender synthetic: horizontal field of view, principal point at the centre.
        let (w, h) = super::image_size(&frames[0].color).map_err(|e| ImportError::file(&frames[0].color, e.to_string()))?;
        let f = 0.5 * w as f64 / (0.5 * angle).tan();
        if !(f.is_finite() && f > 0.0) {
            return Err(ImportError::at(&path, line_of(&text, "camera_angle_x", 0), format!("camera_angle_x {angle} is not a field of view")));
        }
        (k.fl_x, k.fl_y, k.cx, k.cy) = (Some(f), k.fl_y.or(Some(f)), k.cx.or(Some(w as f64 / 2.0)), k.cy.or(Some(h as f64 / 2.0)));
    }
    let need = |v: Option<f64>, name: &str| v.ok_or_else(|| ImportError::file(&path, format!("no `{name}` (top level or per frame)")));
    let pinhole = Pinhole { fx: need(k.fl_x, "fl_x")?, fy: need(k.fl_y, "fl_y")?, cx: need(k.cx, "cx")? - 0.5, cy: need(k.cy, "cy")? - 0.5 };
    if k.k4.is_some_and(|v| v != 0.0) {
        return Err(ImportError::at(&path, line_of(&text, "\"k4\"", 0), "k4 is not supported: plumb's distortion is OpenCV k1 k2 p1 p2 k3"));
    }
    let d = [k.k1, k.k2, k.p1, k.p2, k.k3].map(|v| v.unwrap_or(0.0));
    let distortion = d.iter().any(|v| *v != 0.0).then_some(d);
    if let (Some(w), Some(h)) = (k.w, k.h) {
        let size = super::image_size(&frames[0].color).map_err(|e| ImportError::file(&frames[0].color, e.to_string()))?;
        if size != (w, h) {
            return Err(ImportError::file(&path, format!("w, h = {w}x{h} but {} is {}x{}", frames[0].color.display(), size.0, size.1)));
        }
    }
    Ok(Source {
        root,
        pinhole,
        distortion,
        depth_units_per_metre: Some(1000.0),
        frames,
        notes: Vec::new(),
        camera_from: path.display().to_string(),
        description: format!("imported from nerfstudio {}", path.display()),
    })
}

/// serde_json's message without its " at line L column C" (the line is said in front).
fn strip_position(msg: &str) -> String {
    match msg.rfind(" at line ") {
        Some(i) => msg[..i].to_string(),
        None => msg.to_string(),
    }
}

/// 1-based line of the first `needle` at or after byte `from` (1 when absent).
fn line_of(text: &str, needle: &str, from: usize) -> usize {
    let from = from.min(text.len());
    match text[from..].find(needle) {
        Some(i) => text[..from + i].matches('\n').count() + 1,
        None => 1,
    }
}
