//! Grey image pyramids: level 0 is the frame's luma in [0, 1], each further level a 2x2 box
//! average of the one below (pixel centres: x_{l+1} = (x_l - 0.5) / 2). Buffers are reused
//! from frame to frame, so a pyramid of the same size allocates once.

/// One grey image, row-major.
#[derive(Debug, Clone, Default)]
pub struct Plane {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Plane {
    /// Bilinear sample with the border clamped (callers keep windows inside the image).
    #[inline]
    pub fn sample(&self, x: f32, y: f32) -> f32 {
        let xc = x.clamp(0.0, (self.width - 1) as f32);
        let yc = y.clamp(0.0, (self.height - 1) as f32);
        let (x0, y0) = (xc.floor() as usize, yc.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (xc - x0 as f32, yc - y0 as f32);
        let row0 = &self.data[y0 * self.width..];
        let row1 = &self.data[y1 * self.width..];
        let top = row0[x0] + (row0[x1] - row0[x0]) * fx;
        let bottom = row1[x0] + (row1[x1] - row1[x0]) * fx;
        top + (bottom - top) * fy
    }

    /// Whether a window of `radius` around (x, y), one pixel more for the gradient, is inside.
    #[inline]
    pub fn holds_window(&self, x: f32, y: f32, radius: usize) -> bool {
        let m = radius as f32 + 1.0;
        x >= m && y >= m && x <= self.width as f32 - 1.0 - m && y <= self.height as f32 - 1.0 - m
    }

    fn resize(&mut self, width: usize, height: usize) {
        self.width = width;
        self.height = height;
        self.data.resize(width * height, 0.0);
    }
}

/// A frame's grey pyramid.
#[derive(Debug, Clone, Default)]
pub struct Pyramid {
    levels: Vec<Plane>,
    used: usize,
}

/// Levels stop before an image side would fall below this many pixels.
const MIN_SIDE: usize = 16;

impl Pyramid {
    /// Builds the pyramid of an 8-bit RGB frame (`rgb.len() == 3 * width * height`, checked by
    /// the caller) with up to `levels` levels.
    pub fn build_from_rgb(&mut self, rgb: &[u8], width: usize, height: usize, levels: usize) {
        debug_assert_eq!(rgb.len(), 3 * width * height);
        if self.levels.is_empty() {
            self.levels.push(Plane::default());
        }
        let base = &mut self.levels[0];
        base.resize(width, height);
        // Rec. 601 luma, as the reference views' grey images.
        for (g, px) in base.data.iter_mut().zip(rgb.chunks_exact(3)) {
            *g = (0.299 * px[0] as f32 + 0.587 * px[1] as f32 + 0.114 * px[2] as f32) * (1.0 / 255.0);
        }
        self.used = 1;
        while self.used < levels.max(1) {
            let (w, h) = (self.levels[self.used - 1].width / 2, self.levels[self.used - 1].height / 2);
            if w < MIN_SIDE || h < MIN_SIDE {
                break;
            }
            if self.levels.len() == self.used {
                self.levels.push(Plane::default());
            }
            let (below, above) = self.levels.split_at_mut(self.used);
            let src = &below[self.used - 1];
            let dst = &mut above[0];
            dst.resize(w, h);
            for y in 0..h {
                let r0 = &src.data[2 * y * src.width..];
                let r1 = &src.data[(2 * y + 1) * src.width..];
                for x in 0..w {
                    dst.data[y * w + x] = 0.25 * (r0[2 * x] + r0[2 * x + 1] + r1[2 * x] + r1[2 * x + 1]);
                }
            }
            self.used += 1;
        }
    }

    pub fn levels(&self) -> &[Plane] {
        &self.levels[..self.used]
    }

    /// Level 0's size (0 x 0 before the first build).
    pub fn size(&self) -> (usize, usize) {
        self.levels.first().filter(|_| self.used > 0).map_or((0, 0), |p| (p.width, p.height))
    }
}

/// A level-0 coordinate at `level`.
#[inline]
pub fn to_level(v: f32, level: usize) -> f32 {
    (v + 0.5) / (1u32 << level) as f32 - 0.5
}

/// A level-`level` coordinate at level 0.
#[inline]
pub fn from_level(v: f32, level: usize) -> f32 {
    (v + 0.5) * (1u32 << level) as f32 - 0.5
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_level_halves_the_image_and_keeps_the_mean_and_the_pixel_centres() {
        let (w, h) = (64, 40);
        let rgb: Vec<u8> = (0..w * h)
            .flat_map(|i| {
                let (x, y) = (i % w, i / w);
                let v = ((x * 3 + y * 2) % 256) as u8;
                [v, v, v]
            })
            .collect();
        let mut p = Pyramid::default();
        p.build_from_rgb(&rgb, w, h, 5);
        // 64x40 -> 32x20 -> 16x10 stops: 10 < 16.
        let sizes: Vec<_> = p.levels().iter().map(|l| (l.width, l.height)).collect();
        assert_eq!(sizes, vec![(64, 40), (32, 20)]);
        // A linear ramp averaged 2x2 is the ramp sampled at the coarse pixel's centre.
        let (l0, l1) = (&p.levels()[0], &p.levels()[1]);
        let (x1, y1) = (7.0, 5.0);
        let want = l0.sample(from_level(x1, 1), from_level(y1, 1));
        assert!((l1.sample(x1, y1) - want).abs() < 1e-5);
        assert_eq!(to_level(from_level(3.25, 2), 2), 3.25);
        // Rebuilding at the same size reuses the buffers.
        let before = p.levels()[0].data.as_ptr();
        p.build_from_rgb(&rgb, w, h, 5);
        assert_eq!(before, p.levels()[0].data.as_ptr());
    }
}
