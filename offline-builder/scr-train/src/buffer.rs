//! The training buffer: encoder features of sampled cells of augmented training images, each
//! with what supervises it: the cell's ray in its source camera and that camera's pose (for
//! the reprojection loss) and, where depth is valid, the metric scene coordinate.
//!
//! Augmentation happens on the image before the frozen encoder: brightness, contrast, an
//! in-plane rotation and a scale about the image centre (plumb-scr's `resample` with an
//! affine map), so the head sees features of views the camera did not take. Every cell keeps
//! its source pixel, so targets and rays come from the unaugmented camera.

use nalgebra::{Point3, Vector3};
use plumb_geometry::options::{Validated, count, in_range, positive};
use plumb_geometry::{Camera, OptionError, Pinhole, Pose};
use plumb_scr::{Affine, Encoder, InputGeometry, Photometric, resample};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::TrainError;

/// Augmentation ranges (uniform).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Augmentation {
    /// Added to [0, 1] intensities, +-.
    pub brightness: f32,
    /// Contrast factor in [1 - c, 1 + c].
    pub contrast: f32,
    /// In-plane rotation, +- degrees.
    pub rotation_deg: f64,
    /// Zoom factor in [min, max].
    pub scale_min: f64,
    pub scale_max: f64,
}

impl Default for Augmentation {
    fn default() -> Self {
        Self { brightness: 0.1, contrast: 0.2, rotation_deg: 10.0, scale_min: 0.8, scale_max: 1.25 }
    }
}

impl Augmentation {
    /// Every value in range; keys relative to `[scr.buffer.augmentation]`.
    pub fn validate(&self) -> Validated {
        in_range("brightness", self.brightness, 0.0, 1.0)?;
        in_range("contrast", self.contrast, 0.0, 0.99)?;
        in_range("rotation_deg", self.rotation_deg, 0.0, 180.0)?;
        in_range("scale_min", self.scale_min, 0.1, 10.0)?;
        in_range("scale_max", self.scale_max, 0.1, 10.0)?;
        if self.scale_min > self.scale_max {
            return Err(OptionError::new("scale_min", self.scale_min, format!("must be at most scale_max ({})", self.scale_max)));
        }
        Ok(())
    }
}

/// How the buffer is filled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BufferOptions {
    /// Cells sampled per augmented image.
    pub cells_per_image: usize,
    /// Augmented copies of each training image (0 is taken as 1 here; the build stage reads
    /// 0 as "as many as fill the buffer").
    pub passes: usize,
    pub augmentation: Augmentation,
    /// Depth outside [min, max] is no target.
    pub min_depth_m: f32,
    pub max_depth_m: f32,
    /// A target needs its 3x3 depth neighbourhood within this fraction of its depth.
    pub max_edge_ratio: f32,
    /// Depth of the pseudo target of cells whose prediction projects behind the camera (ACE).
    pub pseudo_depth_m: f32,
    pub seed: u64,
}

impl Default for BufferOptions {
    fn default() -> Self {
        Self {
            cells_per_image: 1024,
            passes: 0,
            augmentation: Augmentation::default(),
            min_depth_m: 0.1,
            max_depth_m: 50.0,
            max_edge_ratio: 0.05,
            pseudo_depth_m: 10.0,
            seed: 0,
        }
    }
}

impl BufferOptions {
    /// Every value in range; keys relative to `[scr.buffer]`.
    pub fn validate(&self) -> Validated {
        count("cells_per_image", self.cells_per_image, 1, 65_536)?;
        count("passes", self.passes, 0, 64)?;
        self.augmentation.validate().map_err(|e| e.under("augmentation"))?;
        in_range("min_depth_m", self.min_depth_m, 0.0, 1000.0)?;
        positive("max_depth_m", self.max_depth_m, 1000.0)?;
        if self.min_depth_m >= self.max_depth_m {
            return Err(OptionError::new("min_depth_m", self.min_depth_m, format!("must be below max_depth_m ({})", self.max_depth_m)));
        }
        in_range("max_edge_ratio", self.max_edge_ratio, 0.0, 10.0)?;
        positive("pseudo_depth_m", self.pseudo_depth_m, 1000.0)
    }
}

/// Depth of a training image: metres per pixel (0 or non-finite = none) of a camera with
/// intrinsics `k` co-located with the colour camera (datasets give depth registered to colour,
/// `Dataset::load_depth_in_colour`, so `k` is the colour camera's at the depth's resolution).
#[derive(Debug, Clone, Copy)]
pub struct DepthMap<'a> {
    pub metres: &'a [f32],
    pub width: usize,
    pub height: usize,
    pub k: Pinhole,
}

impl DepthMap<'_> {
    fn at(&self, x: i64, y: i64) -> Option<f32> {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return None;
        }
        let d = self.metres[y as usize * self.width + x as usize];
        (d.is_finite() && d > 0.0).then_some(d)
    }
}

/// One training image.
pub struct TrainingImage<'a> {
    /// Interleaved 8-bit RGB of `camera`'s size.
    pub rgb: &'a [u8],
    pub camera: Camera,
    /// Camera-to-world.
    pub pose: Pose,
    pub depth: Option<DepthMap<'a>>,
}

/// The filled buffer. Row k of every array is one sample.
#[derive(Debug, Clone, Default)]
pub struct FeatureBuffer {
    pub dim: usize,
    /// n x dim encoder features.
    pub features: Vec<f32>,
    /// Source ray (normalised image coordinates of the unaugmented camera).
    pub ray: Vec<[f32; 2]>,
    /// World-to-camera rotation (row-major) and translation of the sample's image.
    pub rotation: Vec<[f32; 9]>,
    pub translation: Vec<[f32; 3]>,
    /// Focal length in input pixels (reprojection errors are measured in these).
    pub focal_px: Vec<f32>,
    /// Metric scene coordinate, NaN where the depth was not valid.
    pub target: Vec<[f32; 3]>,
    /// ACE's pseudo target: the ray at `pseudo_depth_m`, world.
    pub pseudo: Vec<[f32; 3]>,
    pub images: usize,
}

impl FeatureBuffer {
    pub fn len(&self) -> usize {
        self.ray.len()
    }
    pub fn is_empty(&self) -> bool {
        self.ray.is_empty()
    }
    pub fn with_target(&self) -> usize {
        self.target.iter().filter(|t| t[0].is_finite()).count()
    }
    /// The samples at `rows`, in that order (a region expert's share of the buffer).
    pub fn subset(&self, rows: &[usize]) -> FeatureBuffer {
        fn pick<T: Copy>(v: &[T], rows: &[usize]) -> Vec<T> {
            rows.iter().map(|&i| v[i]).collect()
        }
        let d = self.dim;
        FeatureBuffer {
            dim: d,
            features: rows.iter().flat_map(|&i| self.features[i * d..(i + 1) * d].iter().copied()).collect(),
            ray: pick(&self.ray, rows),
            rotation: pick(&self.rotation, rows),
            translation: pick(&self.translation, rows),
            focal_px: pick(&self.focal_px, rows),
            target: pick(&self.target, rows),
            pseudo: pick(&self.pseudo, rows),
            images: self.images,
        }
    }

    /// Position of sample `i`'s camera (world): `-R^T t`.
    pub fn camera_centre(&self, i: usize) -> Vector3<f64> {
        let (r, t) = (&self.rotation[i], &self.translation[i]);
        Vector3::from_fn(|k, _| -(r[k] as f64 * t[0] as f64 + r[3 + k] as f64 * t[1] as f64 + r[6 + k] as f64 * t[2] as f64))
    }
}

/// Fills a [`FeatureBuffer`] image by image.
pub struct BufferBuilder {
    encoder: Encoder,
    with_s32: bool,
    opts: BufferOptions,
    rng: rand_chacha::ChaCha8Rng,
    planar: Vec<f32>,
    cells: Vec<usize>,
    pub buffer: FeatureBuffer,
}

impl BufferBuilder {
    pub fn new(encoder: Encoder, with_s32: bool, opts: BufferOptions) -> Self {
        let dim = encoder.feature_dim(with_s32);
        let (r, c) = encoder.grid();
        let cells = encoder.geometry().image_cells();
        Self {
            encoder,
            with_s32,
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(opts.seed),
            opts,
            planar: vec![0.0; dim * r * c],
            cells,
            buffer: FeatureBuffer { dim, ..Default::default() },
        }
    }

    pub fn geometry(&self) -> InputGeometry {
        *self.encoder.geometry()
    }

    /// Adds `passes` augmented copies of `img`.
    pub fn add(&mut self, img: &TrainingImage) -> Result<(), TrainError> {
        let (w, h) = (img.camera.width as usize, img.camera.height as usize);
        if img.rgb.len() != 3 * w * h {
            return Err(TrainError::BadInput(format!("image of {} bytes for a {w}x{h} camera", img.rgb.len())));
        }
        let geom = self.geometry();
        let k = img.camera.pinhole;
        let cam_in = geom.scale_camera(&img.camera);
        let cw = self.buffer.rotation.len();
        let _ = cw;
        let inv = img.pose.inverse();
        let rot = inv.rotation.to_rotation_matrix().into_inner();
        let rotation: [f32; 9] = std::array::from_fn(|i| rot[(i / 3, i % 3)] as f32);
        let t = inv.translation.vector;
        let translation = [t.x as f32, t.y as f32, t.z as f32];
        for _ in 0..self.opts.passes.max(1) {
            let a = self.opts.augmentation;
            let (map, photo) = if self.opts.augmentation == Augmentation::NONE {
                (Affine::resize(w, h, &geom), Photometric::IDENTITY)
            } else {
                let angle = self.rng.random_range(-a.rotation_deg..=a.rotation_deg).to_radians();
                let zoom = if a.scale_max > a.scale_min { self.rng.random_range(a.scale_min..=a.scale_max) } else { a.scale_min };
                let photo = Photometric {
                    brightness: if a.brightness > 0.0 { self.rng.random_range(-a.brightness..=a.brightness) } else { 0.0 },
                    contrast: if a.contrast > 0.0 { self.rng.random_range(1.0 - a.contrast..=1.0 + a.contrast) } else { 1.0 },
                };
                (augmented(w, h, &geom, angle, zoom), photo)
            };
            resample(img.rgb, w, h, &map, photo, &geom, self.encoder.input_mut())?;
            self.encoder.run()?;
            self.encoder.assemble(self.with_s32, &mut self.planar)?;
            let (_, cols) = self.encoder.grid();
            let (rows, _) = self.encoder.grid();
            let n = rows * cols;
            let dim = self.buffer.dim;
            let take = self.opts.cells_per_image.min(self.cells.len());
            // Partial Fisher-Yates: `take` distinct cells.
            for j in 0..take {
                let pick = self.rng.random_range(j..self.cells.len());
                self.cells.swap(j, pick);
            }
            for j in 0..take {
                let cell = self.cells[j];
                let (x, y) = geom.cell_centre(cell / cols, cell % cols);
                let (sx, sy) = map.apply(x, y);
                if !(sx >= -0.5 && sy >= -0.5 && sx <= w as f64 - 0.5 && sy <= h as f64 - 0.5) {
                    continue;
                }
                let xn = ((sx - k.cx) / k.fx, (sy - k.cy) / k.fy);
                let target = img.depth.as_ref().and_then(|d| self.depth_target(d, &k, sx, sy)).map(|depth| {
                    let p = img.pose * Point3::new(xn.0 * depth as f64, xn.1 * depth as f64, depth as f64);
                    [p.x as f32, p.y as f32, p.z as f32]
                });
                let pd = self.opts.pseudo_depth_m as f64;
                let pseudo = img.pose * Point3::new(xn.0 * pd, xn.1 * pd, pd);
                for c in 0..dim {
                    self.buffer.features.push(self.planar[c * n + cell]);
                }
                self.buffer.ray.push([xn.0 as f32, xn.1 as f32]);
                self.buffer.rotation.push(rotation);
                self.buffer.translation.push(translation);
                self.buffer.focal_px.push(cam_in.pinhole.fx as f32);
                self.buffer.target.push(target.unwrap_or([f32::NAN; 3]));
                self.buffer.pseudo.push([pseudo.x as f32, pseudo.y as f32, pseudo.z as f32]);
            }
        }
        self.buffer.images += 1;
        Ok(())
    }

    /// Depth at colour pixel (sx, sy), if valid and not on an occlusion edge.
    fn depth_target(&self, d: &DepthMap, k: &Pinhole, sx: f64, sy: f64) -> Option<f32> {
        let dx = ((sx - k.cx) / k.fx * d.k.fx + d.k.cx).round() as i64;
        let dy = ((sy - k.cy) / k.fy * d.k.fy + d.k.cy).round() as i64;
        let v = d.at(dx, dy).filter(|v| *v >= self.opts.min_depth_m && *v <= self.opts.max_depth_m)?;
        let (mut lo, mut hi) = (v, v);
        for oy in -1..=1 {
            for ox in -1..=1 {
                let n = d.at(dx + ox, dy + oy)?;
                lo = lo.min(n);
                hi = hi.max(n);
            }
        }
        (hi - lo <= self.opts.max_edge_ratio * v).then_some(v)
    }
}

impl Augmentation {
    pub const NONE: Self = Self { brightness: 0.0, contrast: 0.0, rotation_deg: 0.0, scale_min: 1.0, scale_max: 1.0 };
}

/// Input pixel -> source pixel for a view rotated by `angle` and zoomed by `zoom` about the
/// image centre, on top of the plain resize.
fn augmented(w: usize, h: usize, geom: &InputGeometry, angle: f64, zoom: f64) -> Affine {
    let base = Affine::resize(w, h, geom);
    let (cx, cy) = ((geom.width as f64 - 1.0) / 2.0, (geom.height as f64 - 1.0) / 2.0);
    let (c, s) = (angle.cos() / zoom, angle.sin() / zoom);
    // q = R(angle) (p - c) / zoom + c, then the resize.
    let m = [[c, -s, cx - c * cx + s * cy], [s, c, cy - s * cx - c * cy]];
    let b = base.0;
    let compose = |r: usize| [b[r][0] * m[0][0] + b[r][1] * m[1][0], b[r][0] * m[0][1] + b[r][1] * m[1][1], b[r][0] * m[0][2] + b[r][1] * m[1][2] + b[r][2]];
    Affine([compose(0), compose(1)])
}

/// Centre and scale of the targets (mean, and the RMS distance from it), the normalisation
/// the head predicts in; from the pseudo targets when no sample has depth.
pub fn normalisation(buf: &FeatureBuffer) -> ([f32; 3], f32) {
    let pts: Vec<Vector3<f64>> = buf.target.iter().filter(|t| t[0].is_finite()).map(|t| Vector3::new(t[0] as f64, t[1] as f64, t[2] as f64)).collect();
    let pts = if pts.is_empty() { buf.pseudo.iter().map(|t| Vector3::new(t[0] as f64, t[1] as f64, t[2] as f64)).collect() } else { pts };
    if pts.is_empty() {
        return ([0.0; 3], 1.0);
    }
    let mean = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
    let rms = (pts.iter().map(|p| (p - mean).norm_squared()).sum::<f64>() / pts.len() as f64).sqrt().max(1e-3);
    ([mean.x as f32, mean.y as f32, mean.z as f32], rms as f32)
}
