//! Images as the models take them: RGB, float32 in [0, 1], planar (CHW).

use std::path::Path;

use crate::error::{FeaturesError, Result};

/// A planar RGB float image.
#[derive(Debug, Clone)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    /// 3 x height x width, values u8 / 255.
    pub data: Vec<f32>,
}

impl RgbImage {
    /// From interleaved 8-bit RGB (HxWx3), as decoded from a file.
    pub fn from_rgb8(width: usize, height: usize, rgb: &[u8]) -> Result<Self> {
        if width == 0 || height == 0 || rgb.len() != width * height * 3 {
            return Err(FeaturesError::InvalidInput(format!("RGB buffer of {} bytes does not match {width}x{height}x3", rgb.len())));
        }
        let n = width * height;
        let mut data = vec![0.0f32; 3 * n];
        for (i, px) in rgb.chunks_exact(3).enumerate() {
            for c in 0..3 {
                data[c * n + i] = px[c] as f32 / 255.0;
            }
        }
        Ok(Self { width, height, data })
    }

    /// From 8-bit grayscale, repeated to three channels (as the reference does).
    pub fn from_gray8(width: usize, height: usize, gray: &[u8]) -> Result<Self> {
        let rgb: Vec<u8> = gray.iter().flat_map(|&g| [g, g, g]).collect();
        Self::from_rgb8(width, height, &rgb)
    }

    /// Reads a PNG or JPEG file.
    pub fn open(path: &Path) -> Result<Self> {
        let err = |reason: String| FeaturesError::Image { path: path.to_path_buf(), reason };
        let img = image::open(path).map_err(|e| err(e.to_string()))?;
        let rgb = img.to_rgb8();
        Self::from_rgb8(rgb.width() as usize, rgb.height() as usize, rgb.as_raw())
    }

    /// Bilinear resize to `width` (height keeps the aspect ratio, rounded), with area
    /// averaging when shrinking so that fine texture does not alias.
    pub fn resized_to_width(&self, width: usize) -> Result<Self> {
        let height = ((self.height as f64 * width as f64 / self.width as f64).round() as usize).max(1);
        self.resized(width, height)
    }

    /// Resize to exactly `width` x `height` (see [`Self::resized_to_width`]).
    pub fn resized(&self, width: usize, height: usize) -> Result<Self> {
        if width == 0 || height == 0 {
            return Err(FeaturesError::InvalidInput("resize size must be positive".into()));
        }
        let (sx, sy) = (self.width as f32 / width as f32, self.height as f32 / height as f32);
        let n_in = self.width * self.height;
        let n = width * height;
        let mut data = vec![0.0f32; 3 * n];
        // Average over the source footprint of each output pixel, sampled bilinearly.
        let taps_x = sx.ceil().max(1.0) as usize;
        let taps_y = sy.ceil().max(1.0) as usize;
        for y in 0..height {
            for x in 0..width {
                for c in 0..3 {
                    let plane = &self.data[c * n_in..(c + 1) * n_in];
                    let mut acc = 0.0;
                    for ty in 0..taps_y {
                        for tx in 0..taps_x {
                            let fx = (x as f32 + (tx as f32 + 0.5) / taps_x as f32) * sx - 0.5;
                            let fy = (y as f32 + (ty as f32 + 0.5) / taps_y as f32) * sy - 0.5;
                            acc += bilinear_clamped(plane, self.width, self.height, fx, fy);
                        }
                    }
                    data[c * n + y * width + x] = acc / (taps_x * taps_y) as f32;
                }
            }
        }
        Ok(Self { width, height, data })
    }
}

fn bilinear_clamped(plane: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (ax, ay) = (x - x0 as f32, y - y0 as f32);
    let top = plane[y0 * w + x0] * (1.0 - ax) + plane[y0 * w + x1] * ax;
    let bot = plane[y1 * w + x0] * (1.0 - ax) + plane[y1 * w + x1] * ax;
    top * (1.0 - ay) + bot * ay
}
