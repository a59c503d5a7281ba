//! The fixed network input: a camera frame resampled to `width` x `height` (480 x 270 by
//! default), padded to multiples of 32 for the ALIKED backbone by replicating the edge rows /
//! columns, centred (270 -> 288: 9 rows above, 9 below). The backbone's stride-8 cells of the
//! padded image are the SCR output cells; only cells whose centre lies on the real image are
//! used (480 x 270: 60 x 34 of the 60 x 36 cells).
//!
//! Training (plumb-scr-train) fills the input through the same [`resample`] with an augmenting
//! similarity transform, so run time and training see identical pixels for identical frames.

use plumb_geometry::{Camera, Pinhole};

use crate::error::{Result, ScrError};

/// Camera frames with a side longer than this are refused (16K is beyond any site camera).
pub const MAX_SOURCE_SIDE: usize = 16384;

/// Output stride of the encoder features the head runs on.
pub const STRIDE: usize = 8;
/// The backbone needs input sides that are multiples of this.
pub const PAD_TO: usize = 32;

/// How the network input follows the camera's aspect ratio (`[scr] keep_aspect`, `keep_pixels`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputSizing {
    /// Exactly `width` x `height` (the image is stretched to it).
    Fixed,
    /// `width` wide, as tall as the camera's aspect says (a 4:3 camera: 480 x 360).
    KeepWidth,
    /// The camera's aspect at no more pixels than `width` x `height` (a 4:3 camera: 416 x 312;
    /// a camera as wide as the nominal size or wider: as `KeepWidth`).
    KeepPixels,
}

impl InputSizing {
    /// From the builder's two keys (`keep_pixels` only matters with `keep_aspect`).
    pub fn from_keys(keep_aspect: bool, keep_pixels: bool) -> Self {
        match (keep_aspect, keep_pixels) {
            (false, _) => Self::Fixed,
            (true, false) => Self::KeepWidth,
            (true, true) => Self::KeepPixels,
        }
    }
}

/// Size of the network input and where the image sits in the padded tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputGeometry {
    pub width: usize,
    pub height: usize,
    pub padded_width: usize,
    pub padded_height: usize,
    pub pad_left: usize,
    pub pad_top: usize,
}

impl InputGeometry {
    /// `width` x `height` image pixels, each side at least 32 and at most 4096.
    pub fn new(width: usize, height: usize) -> Result<Self> {
        if !(PAD_TO..=4096).contains(&width) || !(PAD_TO..=4096).contains(&height) {
            return Err(ScrError::BadOptions(format!("SCR input size {width}x{height}: each side must be in 32..=4096")));
        }
        let up = |n: usize| n.div_ceil(PAD_TO) * PAD_TO;
        let (padded_width, padded_height) = (up(width), up(height));
        Ok(Self { width, height, padded_width, padded_height, pad_left: (padded_width - width) / 2, pad_top: (padded_height - height) / 2 })
    }

    /// Cells of the stride-8 grid over the padded input: (rows, cols).
    pub fn grid(&self) -> (usize, usize) {
        (self.padded_height / STRIDE, self.padded_width / STRIDE)
    }

    /// Centre of cell (row, col) in input-image pixels (pixel-centre convention).
    pub fn cell_centre(&self, row: usize, col: usize) -> (f64, f64) {
        let c = (STRIDE as f64 - 1.0) / 2.0;
        ((STRIDE * col) as f64 + c - self.pad_left as f64, (STRIDE * row) as f64 + c - self.pad_top as f64)
    }

    /// Whether the centre of cell (row, col) lies on the image (not in the padding).
    pub fn cell_on_image(&self, row: usize, col: usize) -> bool {
        let (x, y) = self.cell_centre(row, col);
        x >= -0.5 && y >= -0.5 && x <= self.width as f64 - 0.5 && y <= self.height as f64 - 0.5
    }

    /// Indices (row * cols + col) of the cells on the image, row-major.
    pub fn image_cells(&self) -> Vec<usize> {
        let (rows, cols) = self.grid();
        (0..rows).flat_map(|r| (0..cols).map(move |c| (r, c))).filter(|&(r, c)| self.cell_on_image(r, c)).map(|(r, c)| r * cols + c).collect()
    }

    /// Elements of the padded planar input tensor (3 x padded_height x padded_width).
    pub fn tensor_len(&self) -> usize {
        3 * self.padded_width * self.padded_height
    }

    /// Intrinsics of `camera` at the input resolution (c maps to (c + 0.5) s - 0.5). The lens
    /// distortion, defined on normalised coordinates, is unchanged.
    pub fn scale_camera(&self, camera: &Camera) -> Camera {
        let (sx, sy) = (self.width as f64 / camera.width as f64, self.height as f64 / camera.height as f64);
        let k = &camera.pinhole;
        Camera {
            width: self.width as u32,
            height: self.height as u32,
            pinhole: Pinhole { fx: k.fx * sx, fy: k.fy * sy, cx: (k.cx + 0.5) * sx - 0.5, cy: (k.cy + 0.5) * sy - 0.5 },
            distortion: camera.distortion,
        }
    }

    /// The input size for a `camera_width` x `camera_height` camera, `width` x `height` sized
    /// as `sizing` says.
    pub fn for_camera(width: usize, height: usize, sizing: InputSizing, camera_width: u32, camera_height: u32) -> Result<Self> {
        if sizing == InputSizing::Fixed || camera_width == 0 || camera_height == 0 {
            return Self::new(width, height);
        }
        let even = |v: f64| ((v / 2.0).round() as usize * 2).max(PAD_TO);
        let aspect = camera_width as f64 / camera_height as f64;
        // A camera taller than the nominal size (4:3 against 16:9) gets its pixel count, not
        // its width, so the encoder's cost does not grow with the aspect ratio.
        if sizing == InputSizing::KeepPixels && aspect < width as f64 / height as f64 {
            let w = even((width as f64 * height as f64 * aspect).sqrt());
            return Self::new(w, even(w as f64 / aspect));
        }
        Self::new(width, even(width as f64 / aspect))
    }
}

/// A 2D affine map from input-image pixels to source pixels: `src = a * (x, y, 1)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Affine(pub [[f64; 3]; 2]);

impl Affine {
    /// The plain resize of a `src_w` x `src_h` image to the input size.
    pub fn resize(src_w: usize, src_h: usize, geom: &InputGeometry) -> Self {
        let (sx, sy) = (src_w as f64 / geom.width as f64, src_h as f64 / geom.height as f64);
        Self([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5]])
    }

    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let a = &self.0;
        (a[0][0] * x + a[0][1] * y + a[0][2], a[1][0] * x + a[1][1] * y + a[1][2])
    }

    /// Source pixels per input pixel (the larger singular value, roughly).
    fn footprint(&self) -> f64 {
        let a = &self.0;
        (a[0][0].hypot(a[1][0])).max(a[0][1].hypot(a[1][1]))
    }
}

/// Photometric change: `v' = clamp((v - 0.5) * contrast + 0.5 + brightness, 0, 1)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Photometric {
    pub brightness: f32,
    pub contrast: f32,
}

impl Photometric {
    pub const IDENTITY: Self = Self { brightness: 0.0, contrast: 1.0 };
}

/// Fills the planar padded input `out` (len [`InputGeometry::tensor_len`]) from interleaved
/// 8-bit RGB `src` (`src_w` x `src_h`): each input pixel averages taps sampled bilinearly at
/// `map` of its footprint (round(shrink factor) taps per side, against aliasing), source
/// coordinates clamped to the image; then the padding replicates the edges. No allocation.
pub fn resample(src: &[u8], src_w: usize, src_h: usize, map: &Affine, photo: Photometric, geom: &InputGeometry, out: &mut [f32]) -> Result<()> {
    if src_w == 0 || src_h == 0 || src.len() != 3 * src_w * src_h {
        return Err(ScrError::BadInput(format!("RGB buffer of {} bytes does not match {src_w}x{src_h}x3", src.len())));
    }
    if out.len() != geom.tensor_len() {
        return Err(ScrError::BadInput(format!("input buffer of {} values, expected {}", out.len(), geom.tensor_len())));
    }
    let (wp, hp) = (geom.padded_width, geom.padded_height);
    let plane = wp * hp;
    // Plain bilinear up to 1.5x shrinking; beyond, round(footprint)^2 taps average the footprint.
    let taps = map.footprint().round().clamp(1.0, 8.0) as usize;
    let inv_taps = 1.0 / (taps * taps) as f32;
    let (maxx, maxy) = ((src_w - 1) as f64, (src_h - 1) as f64);
    let scale = photo.contrast / 255.0;
    let offset = 0.5 - 0.5 * photo.contrast + photo.brightness;
    for y in 0..geom.height {
        let row = (y + geom.pad_top) * wp + geom.pad_left;
        for x in 0..geom.width {
            let mut acc = [0.0f32; 3];
            for ty in 0..taps {
                for tx in 0..taps {
                    let ox = x as f64 - 0.5 + (tx as f64 + 0.5) / taps as f64;
                    let oy = y as f64 - 0.5 + (ty as f64 + 0.5) / taps as f64;
                    let (sx, sy) = map.apply(ox, oy);
                    let (sx, sy) = (sx.clamp(0.0, maxx), sy.clamp(0.0, maxy));
                    let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
                    let (x1, y1) = ((x0 + 1).min(src_w - 1), (y0 + 1).min(src_h - 1));
                    let (ax, ay) = ((sx - x0 as f64) as f32, (sy - y0 as f64) as f32);
                    let w = [(1.0 - ax) * (1.0 - ay), ax * (1.0 - ay), (1.0 - ax) * ay, ax * ay];
                    let idx = [3 * (y0 * src_w + x0), 3 * (y0 * src_w + x1), 3 * (y1 * src_w + x0), 3 * (y1 * src_w + x1)];
                    for (c, a) in acc.iter_mut().enumerate() {
                        *a += w[0] * src[idx[0] + c] as f32 + w[1] * src[idx[1] + c] as f32 + w[2] * src[idx[2] + c] as f32 + w[3] * src[idx[3] + c] as f32;
                    }
                }
            }
            for (c, a) in acc.iter().enumerate() {
                out[c * plane + row + x] = (a * inv_taps * scale + offset).clamp(0.0, 1.0);
            }
        }
    }
    // Replicate padding: columns first (within the image rows), then whole rows.
    for c in 0..3 {
        let p = &mut out[c * plane..(c + 1) * plane];
        for y in geom.pad_top..geom.pad_top + geom.height {
            let r = &mut p[y * wp..(y + 1) * wp];
            let (l, rr) = (r[geom.pad_left], r[geom.pad_left + geom.width - 1]);
            r[..geom.pad_left].fill(l);
            r[geom.pad_left + geom.width..].fill(rr);
        }
        for y in 0..geom.pad_top {
            p.copy_within(geom.pad_top * wp..(geom.pad_top + 1) * wp, y * wp);
        }
        let last = geom.pad_top + geom.height - 1;
        for y in last + 1..hp {
            p.copy_within(last * wp..(last + 1) * wp, y * wp);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geometry_of_the_default_input() {
        let g = InputGeometry::new(480, 270).unwrap();
        assert_eq!((g.padded_width, g.padded_height, g.pad_left, g.pad_top), (480, 288, 0, 9));
        assert_eq!(g.grid(), (36, 60));
        assert_eq!(g.image_cells().len(), 60 * 34);
        assert_eq!(g.cell_centre(1, 0), (3.5, 2.5));
        assert!(!g.cell_on_image(0, 0) && !g.cell_on_image(35, 0) && g.cell_on_image(34, 59));
        assert!(InputGeometry::new(8, 270).is_err());
        let size = |sizing, w, h| {
            let g = InputGeometry::for_camera(480, 270, sizing, w, h).unwrap();
            (g.width, g.height)
        };
        assert_eq!(size(InputSizing::KeepWidth, 640, 480), (480, 360));
        assert_eq!(size(InputSizing::Fixed, 640, 480), (480, 270));
        // 4:3 at about the pixels of 480 x 270 (416 x 312 = 129 792 against 129 600).
        assert_eq!(size(InputSizing::KeepPixels, 640, 480), (416, 312));
        assert_eq!(size(InputSizing::KeepPixels, 1920, 1080), (480, 270));
        assert_eq!(size(InputSizing::KeepPixels, 2000, 500), (480, 120));
    }

    #[test]
    fn identity_resample_copies_pixels_and_replicates_the_padding() {
        let g = InputGeometry::new(40, 36).unwrap();
        let src: Vec<u8> = (0..40 * 36 * 3).map(|i| (i % 251) as u8).collect();
        let mut out = vec![0.0; g.tensor_len()];
        resample(&src, 40, 36, &Affine::resize(40, 36, &g), Photometric::IDENTITY, &g, &mut out).unwrap();
        let (wp, hp) = (g.padded_width, g.padded_height);
        assert_eq!((wp, hp, g.pad_left, g.pad_top), (64, 64, 12, 14));
        let at = |c: usize, x: usize, y: usize| out[c * wp * hp + y * wp + x];
        for (x, y) in [(0, 0), (39, 35), (17, 3)] {
            for c in 0..3 {
                assert!((at(c, x + 12, y + 14) - src[3 * (y * 40 + x) + c] as f32 / 255.0).abs() < 1e-6);
            }
        }
        assert_eq!(at(1, 0, 0), at(1, 12, 14));
        assert_eq!(at(2, 63, 63), at(2, 12 + 39, 14 + 35));
        let e = resample(&src[1..], 40, 36, &Affine::resize(40, 36, &g), Photometric::IDENTITY, &g, &mut out).unwrap_err();
        assert!(e.to_string().contains("does not match"), "{e}");
    }
}
