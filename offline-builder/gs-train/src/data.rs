//! Training views from a dataset folder: colour box-filtered to 1/downscale, sensor depth
//! registered to the colour camera by plumb-dataset (`load_depth_in_colour`: the depth camera's
//! intrinsics and offset applied) and read at the nearest full-resolution pixel, and the RGB-D
//! initialisation from the training frames.

use plumb_dataset::{Dataset, Frame, scale_pinhole};
use plumb_gaussians::{Gaussians, InitOptions, InitStats, RgbdFrame, init_from_rgbd};
use plumb_geometry::Pose;
use plumb_render::RenderCamera;

use crate::TrainError;
use crate::loss::depth_mask;

/// One view at training resolution.
#[derive(Debug, Clone)]
pub struct View {
    pub name: String,
    pub cam: RenderCamera,
    /// Linear [0, 1] RGB, row-major.
    pub color: Vec<[f32; 3]>,
    /// Sensor depth in the colour camera, metres, 0 where none.
    pub depth: Vec<f32>,
    /// Pixels the depth loss uses (measured, away from depth edges).
    pub depth_valid: Vec<bool>,
}

fn pose_of(ds: &Dataset, f: &Frame) -> Result<Pose, TrainError> {
    ds.load_pose(f)?.ok_or_else(|| TrainError::MissingPose(f.name.clone()))
}

/// Loads `frames` at 1/`downscale` of the colour resolution.
pub fn load_views(ds: &Dataset, frames: &[&Frame], downscale: u32, depth_edge: f32) -> Result<Vec<View>, TrainError> {
    let cc = ds.color_camera();
    let s = downscale.max(1);
    let (w, h) = (cc.width / s, cc.height / s);
    if w == 0 || h == 0 {
        return Err(TrainError::BadDownscale(downscale, cc.width, cc.height));
    }
    let k = scale_pinhole(&cc.pinhole, 1.0 / s as f64, 1.0 / s as f64);
    let depth_k = cc.pinhole;
    let mut views = Vec::with_capacity(frames.len());
    for f in frames {
        let pose = pose_of(ds, f)?;
        let cam = RenderCamera::new(w, h, &k, &pose)?;
        let img = ds.load_color(f)?;
        let mut color = vec![[0.0f32; 3]; (w * h) as usize];
        for y in 0..h {
            for x in 0..w {
                let mut acc = [0.0f32; 3];
                for dy in 0..s {
                    for dx in 0..s {
                        let p = img.get_pixel((x * s + dx).min(img.width() - 1), (y * s + dy).min(img.height() - 1)).0;
                        for c in 0..3 {
                            acc[c] += p[c] as f32;
                        }
                    }
                }
                color[(y * w + x) as usize] = acc.map(|v| v / (255.0 * (s * s) as f32));
            }
        }
        let mut depth = vec![0.0f32; (w * h) as usize];
        if let Some(d) = ds.load_depth_in_colour(f)? {
            for y in 0..h {
                for x in 0..w {
                    let (xn, yn) = ((x as f64 - k.cx) / k.fx, (y as f64 - k.cy) / k.fy);
                    let (u, v) = ((depth_k.fx * xn + depth_k.cx).round(), (depth_k.fy * yn + depth_k.cy).round());
                    if u >= 0.0 && v >= 0.0 {
                        depth[(y * w + x) as usize] = d.at(u as u32, v as u32).unwrap_or(0.0);
                    }
                }
            }
        }
        let depth_valid = depth_mask(&depth, w as usize, h as usize, depth_edge);
        views.push(View { name: f.name.clone(), cam, color, depth, depth_valid });
    }
    Ok(views)
}

/// Flat-disc Gaussians from the RGB-D of `frames` (plumb-gaussians' initialisation).
pub fn init_gaussians(ds: &Dataset, frames: &[&Frame], opts: &InitOptions) -> Result<(Gaussians, InitStats), TrainError> {
    let depth_k = ds.color_camera().pinhole;
    let mut loaded = Vec::new();
    for f in frames {
        let color = ds.load_color(f)?;
        let Some(depth) = ds.load_depth_in_colour(f)? else { continue };
        loaded.push((color, depth, pose_of(ds, f)?));
    }
    let rgbd: Vec<RgbdFrame> = loaded
        .iter()
        .map(|(c, d, pose)| RgbdFrame {
            color: c.as_raw(),
            color_size: c.dimensions(),
            color_k: ds.color_camera().pinhole,
            depth: &d.metres,
            depth_size: (d.width, d.height),
            depth_k,
            pose: *pose,
        })
        .collect();
    if rgbd.is_empty() {
        return Err(TrainError::NoDepth);
    }
    Ok(init_from_rgbd(&rgbd, opts)?)
}
