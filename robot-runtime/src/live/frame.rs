//! A camera frame off the wire: its header checked, its camera chosen, its pixels converted
//! into a preallocated RGB image. Nothing here allocates unless the frame size changes.

use plumb_geometry::Camera;
use plumb_messages::{FRAME_FLAG_INTRINSICS, FrameHeader, MAX_FRAME_SIDE, PixelFormat, Reason, VERSION};

/// Frames stamped further than this in the future (CLOCK_MONOTONIC) are refused.
const MAX_FUTURE_NS: u64 = 1_000_000_000;

/// The camera of a frame: its own pinhole intrinsics when it carries them, else the bundle's
/// camera (scaled to the frame when only the resolution differs).
pub fn frame_camera(h: &FrameHeader, bundle_camera: &Camera) -> Result<Camera, Reason> {
    if h.flags & FRAME_FLAG_INTRINSICS != 0 {
        let [fx, fy, cx, cy] = h.intrinsics;
        if !h.intrinsics.iter().all(|v| v.is_finite()) {
            return Err(Reason::BadIntrinsics);
        }
        let cam = Camera::pinhole(h.width, h.height, fx, fy, cx, cy);
        return cam.validate().map(|()| cam).map_err(|_| Reason::BadIntrinsics);
    }
    if h.width == bundle_camera.width && h.height == bundle_camera.height {
        return Ok(*bundle_camera);
    }
    let aspect = |w: u32, hh: u32| w as f64 / hh as f64;
    if (aspect(h.width, h.height) / aspect(bundle_camera.width, bundle_camera.height) - 1.0).abs() > 0.01 {
        return Err(Reason::FrameSize);
    }
    Ok(bundle_camera.resized(h.width, h.height))
}

/// Everything about a header that can be checked without the pixels.
pub fn check_header(h: &FrameHeader, payload_len: usize, camera_id: u64, now_mono_ns: u64) -> Result<PixelFormat, Reason> {
    if h.version != VERSION {
        return Err(Reason::BadVersion);
    }
    let format = PixelFormat::try_from(h.format).map_err(|_| Reason::PixelFormat)?;
    if u64::from(h.camera_id) != camera_id {
        return Err(Reason::UnknownCamera);
    }
    if h.width < 16 || h.height < 16 || h.width > MAX_FRAME_SIDE || h.height > MAX_FRAME_SIDE {
        return Err(Reason::FrameSize);
    }
    if (h.stride as u64) < h.width as u64 * format.bytes_per_pixel() as u64 {
        return Err(Reason::FrameSize);
    }
    if payload_len as u64 != h.stride as u64 * h.height as u64 {
        return Err(Reason::PayloadLength);
    }
    if h.mono_ns == 0 || h.mono_ns > now_mono_ns.saturating_add(MAX_FUTURE_NS) {
        return Err(Reason::BadStamp);
    }
    Ok(format)
}

/// Converts the payload into `out` (resized only when the frame size changed).
pub fn to_rgb(h: &FrameHeader, format: PixelFormat, payload: &[u8], out: &mut image::RgbImage) {
    let (w, ht) = (h.width as usize, h.height as usize);
    if out.width() != h.width || out.height() != h.height {
        *out = image::RgbImage::new(h.width, h.height);
    }
    let dst: &mut [u8] = out;
    let bpp = format.bytes_per_pixel() as usize;
    for y in 0..ht {
        let row = &payload[y * h.stride as usize..][..w * bpp];
        let drow = &mut dst[y * w * 3..][..w * 3];
        match format {
            PixelFormat::Rgb8 => drow.copy_from_slice(row),
            PixelFormat::Bgr8 => {
                for (d, s) in drow.chunks_exact_mut(3).zip(row.chunks_exact(3)) {
                    d.copy_from_slice(&[s[2], s[1], s[0]]);
                }
            }
            PixelFormat::Mono8 => {
                for (d, &s) in drow.chunks_exact_mut(3).zip(row) {
                    d.fill(s);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(w: u32, h: u32) -> FrameHeader {
        FrameHeader { version: VERSION, format: PixelFormat::Rgb8 as u32, width: w, height: h, stride: w * 3, mono_ns: 1000, ..Default::default() }
    }

    #[test]
    fn garbage_headers_are_refused_with_their_reason() {
        let ok = header(64, 48);
        let len = 64 * 48 * 3;
        assert_eq!(check_header(&ok, len, 0, 2000), Ok(PixelFormat::Rgb8));
        assert_eq!(check_header(&ok, len - 1, 0, 2000), Err(Reason::PayloadLength));
        assert_eq!(check_header(&FrameHeader { version: 2, ..ok }, len, 0, 2000), Err(Reason::BadVersion));
        assert_eq!(check_header(&FrameHeader { format: 9, ..ok }, len, 0, 2000), Err(Reason::PixelFormat));
        assert_eq!(check_header(&FrameHeader { camera_id: 3, ..ok }, len, 0, 2000), Err(Reason::UnknownCamera));
        assert_eq!(check_header(&FrameHeader { width: 0, stride: 0, ..ok }, 0, 0, 2000), Err(Reason::FrameSize));
        assert_eq!(check_header(&FrameHeader { width: 100_000, stride: 300_000, ..ok }, len, 0, 2000), Err(Reason::FrameSize));
        assert_eq!(check_header(&FrameHeader { stride: 10, ..ok }, 10 * 48, 0, 2000), Err(Reason::FrameSize));
        assert_eq!(check_header(&FrameHeader { mono_ns: 5_000_000_000, ..ok }, len, 0, 2000), Err(Reason::BadStamp));
    }

    #[test]
    fn the_frame_camera_is_its_own_scaled_or_refused() {
        let bundle = Camera::pinhole(640, 480, 500.0, 500.0, 319.5, 239.5);
        assert_eq!(frame_camera(&header(640, 480), &bundle), Ok(bundle));
        assert_eq!(frame_camera(&header(320, 240), &bundle).unwrap().width, 320);
        assert_eq!(frame_camera(&header(640, 360), &bundle), Err(Reason::FrameSize));
        let own = FrameHeader { flags: FRAME_FLAG_INTRINSICS, intrinsics: [400.0, 400.0, 320.0, 180.0], ..header(640, 360) };
        assert_eq!(frame_camera(&own, &bundle).unwrap().pinhole.fx, 400.0);
        let nan = FrameHeader { intrinsics: [f64::NAN, 400.0, 320.0, 180.0], ..own };
        assert_eq!(frame_camera(&nan, &bundle), Err(Reason::BadIntrinsics));
        let absurd = FrameHeader { intrinsics: [1.0, 1.0, 320.0, 180.0], ..own };
        assert_eq!(frame_camera(&absurd, &bundle), Err(Reason::BadIntrinsics));
    }

    #[test]
    fn pixels_convert_from_every_format() {
        let mut out = image::RgbImage::new(1, 1);
        let h = FrameHeader { format: PixelFormat::Bgr8 as u32, stride: 20 * 3 + 4, ..header(20, 16) };
        let mut payload = vec![0u8; (h.stride * h.height) as usize];
        payload[0..3].copy_from_slice(&[1, 2, 3]);
        to_rgb(&h, PixelFormat::Bgr8, &payload, &mut out);
        assert_eq!((out.width(), out.height()), (20, 16));
        assert_eq!(out.get_pixel(0, 0).0, [3, 2, 1]);
        let h = FrameHeader { format: PixelFormat::Mono8 as u32, stride: 20, ..header(20, 16) };
        let payload = vec![7u8; 20 * 16];
        to_rgb(&h, PixelFormat::Mono8, &payload, &mut out);
        assert_eq!(out.get_pixel(5, 5).0, [7, 7, 7]);
    }
}
