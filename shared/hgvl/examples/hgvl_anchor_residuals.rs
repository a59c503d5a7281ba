//! Does a published pose fit its own evidence better than the truth does? For each named frame:
//! the fix's anchors (its inlier keypoints with their map points) reprojected at the published
//! pose and at the ground-truth pose (RMS, pixels), and how far the anchors' map points lie from
//! the frame's own depth seen from the truth (median |difference|, metres; needs the frame's
//! depth image). A pose that fits its anchors better than the truth, with map points that agree
//! with the true depth, is wrong because of its keypoints, not the map (shared/hgvl/README.md
//! "Shared errors"). The acceptance rule is off here: the pose is the solver's, published or not.
//!
//! `cargo run --release -p plumb-hgvl --example hgvl_anchor_residuals -- BUNDLE QUERY_DIR FRAME...`

use std::path::Path;
use std::sync::Arc;

use nalgebra::Point3;
use plumb_bundle::Bundle;
use plumb_dataset::Dataset;
use plumb_features::RgbImage;
use plumb_geometry::metrics::pose_errors;
use plumb_geometry::{Camera, Pose};
use plumb_hgvl::{Anchor, Hgvl, HgvlOptions};

type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// RMS reprojection error of `anchors` at `pose` (camera-to-world), pixels.
fn rms_at(anchors: &[Anchor], pose: &Pose, camera: &Camera) -> f64 {
    let to_cam = pose.inverse();
    let sq: Vec<f64> = anchors
        .iter()
        .filter_map(|a| {
            let p = camera.project(&(to_cam * Point3::from(a.point)).coords)?;
            Some((p.x - a.pixel[0] as f64).powi(2) + (p.y - a.pixel[1] as f64).powi(2))
        })
        .collect();
    (sq.iter().sum::<f64>() / sq.len().max(1) as f64).sqrt()
}

fn main() -> Res<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [bundle, query, frames @ ..] = args.as_slice() else {
        return Err("usage: hgvl_anchor_residuals BUNDLE QUERY_DIR FRAME...".into());
    };
    let bundle = Arc::new(Bundle::load(Path::new(bundle))?);
    // The acceptance rule off: the pose the solver found, whether the rule publishes it or not.
    let mut opts = HgvlOptions::default();
    opts.acceptance.enabled = false;
    let mut hgvl = Hgvl::open(&bundle, &opts)?;
    let ds = Dataset::open(Path::new(query))?;
    let camera = *ds.color_camera();
    for name in frames {
        let f = ds.frames().iter().find(|f| &f.name == name).ok_or_else(|| format!("no frame {name} in {query}"))?;
        let img = ds.load_color(f)?;
        let image = RgbImage::from_rgb8(img.width() as usize, img.height() as usize, img.as_raw())?;
        let truth = ds.load_pose(f)?.ok_or_else(|| format!("{name} has no pose"))?;
        let r = hgvl.localise(&image, &camera, None)?;
        let Some(pose) = r.pose() else {
            println!("{name}: no pose ({:?})", r.outcome.no_pose());
            continue;
        };
        // Anchors are at the working resolution; score them with that camera.
        let working = camera.resized((camera.width as f64 * r.query_scale).round() as u32, (camera.height as f64 * r.query_scale).round() as u32);
        let depth_gap = ds.load_depth_in_colour(f)?.map(|depth| {
            let to_cam = truth.inverse();
            let mut gaps: Vec<f64> = r
                .anchors
                .iter()
                .filter_map(|a| {
                    let z = (to_cam * Point3::from(a.point)).z;
                    let (x, y) = ((a.pixel[0] as f64 / r.query_scale).round() as u32, (a.pixel[1] as f64 / r.query_scale).round() as u32);
                    depth.at(x, y).map(|d| (z - d as f64).abs())
                })
                .collect();
            gaps.sort_by(f64::total_cmp);
            gaps.get(gaps.len() / 2).copied().unwrap_or(f64::NAN)
        });
        let e = pose_errors(&pose, &truth);
        println!(
            "{name}: {:.2} deg / {:.3} m off; {} anchors reproject at {:.2} px RMS at the published pose, {:.2} px at the truth; map points vs the frame's depth: median {}",
            e.rot_deg,
            e.trans_m,
            r.anchors.len(),
            rms_at(&r.anchors, &pose, &working),
            rms_at(&r.anchors, &truth, &working),
            depth_gap.map_or("no depth image".to_string(), |g| format!("{g:.3} m")),
        );
    }
    Ok(())
}
