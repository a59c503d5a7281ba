//! What a second look at a refused fix would give: guided matching at the refused pose.
//!
//! `cargo run --release -p plumb-hgvl --example hgvl_second_look -- BUNDLE QUERY_DIR OUT.json [--every N]`
//!
//! For every frame the fix refuses ("pose not trusted", or fewer PnP inliers than 15) this
//! solves the frame again with the acceptance off and PnP's floor at 6 to get the pose it
//! refused, then runs `Hgvl::localise_at` there (guided matching against the views that see
//! it, PnP, the full acceptance, refinement) and scores both poses against the ground truth.
//! Writes per refused frame: the reason, the refused pose's error, and the second look's
//! outcome and error; and the counts: second looks published, right, wrong (> 10 deg or > 1 m).
//! An evaluation for the team (shared/hgvl/README.md "A second look"), not a runtime path.

use std::path::Path;
use std::sync::Arc;

use plumb_bundle::Bundle;
use plumb_dataset::Dataset;
use plumb_features::RgbImage;
use plumb_geometry::metrics::pose_errors;
use plumb_hgvl::{AcceptanceOptions, Hgvl, HgvlOptions, HgvlOutcome, NoPose, Rejection};
use serde_json::json;

type Res<T> = Result<T, Box<dyn std::error::Error>>;

fn main() -> Res<()> {
    let mut args = std::env::args().skip(1);
    let (Some(bundle), Some(query), Some(out)) = (args.next(), args.next(), args.next()) else {
        return Err("usage: hgvl_second_look BUNDLE QUERY_DIR OUT.json [--every N]".into());
    };
    let mut every = 1usize;
    while let Some(flag) = args.next() {
        let value = args.next().ok_or_else(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--every" => every = value.parse::<usize>()?.max(1),
            other => return Err(format!("unknown flag {other}").into()),
        }
    }
    let bundle = Arc::new(Bundle::load(Path::new(&bundle))?);
    let defaults = HgvlOptions::default();
    let mut fix = Hgvl::open(&bundle, &defaults)?;
    let mut pnp = defaults.pnp;
    pnp.min_inliers = 6;
    let open = HgvlOptions { acceptance: AcceptanceOptions { enabled: false, ..defaults.acceptance }, pnp, ..defaults.clone() };
    let mut refused_pose = Hgvl::open(&bundle, &open)?;

    let ds = Dataset::open(Path::new(&query))?;
    let camera = *ds.color_camera();
    let frames: Vec<_> = ds.frames().iter().step_by(every).cloned().collect();
    let (mut refused, mut looked, mut published, mut right, mut wrong, mut fine) = (0, 0, 0, 0, 0, 0);
    let mut rows = Vec::new();
    for (n, f) in frames.iter().enumerate() {
        eprint!("\rhgvl_second_look: {} of {} frames", n + 1, frames.len());
        let img = ds.load_color(f)?;
        let image = RgbImage::from_rgb8(img.width() as usize, img.height() as usize, img.as_raw())?;
        let Some(gt) = ds.load_pose(f)? else { continue };
        let r = fix.localise(&image, &camera, None)?;
        let reason = match &r.outcome {
            HgvlOutcome::Found(_) => continue,
            HgvlOutcome::NoPose(NoPose::Rejected(Rejection::Ambiguous { .. })) => "ambiguous",
            HgvlOutcome::NoPose(NoPose::Rejected(_)) => "refused",
            HgvlOutcome::NoPose(NoPose::Pnp { .. }) => "pnp",
            HgvlOutcome::NoPose(_) => "other",
        };
        refused += 1;
        let detail = r.outcome.no_pose().map(|n| n.to_string()).unwrap_or_default();
        let first = refused_pose.localise(&image, &camera, None)?;
        let Some(p) = first.pose() else {
            rows.push(json!({"frame": f.name, "reason": reason, "detail": detail, "refused_pose": null}));
            continue;
        };
        let e0 = pose_errors(&p, &gt);
        looked += 1;
        let g = fix.localise_at(&image, &camera, &p)?;
        let second = g.pose().map(|q| pose_errors(&q, &gt));
        if let Some(e) = &second {
            published += 1;
            if e.is_wrong() {
                wrong += 1;
            } else {
                right += 1;
                fine += usize::from(e.rot_deg <= 1.5 && e.trans_m <= 0.05);
            }
        }
        rows.push(json!({
            "frame": f.name, "reason": reason, "detail": detail,
            "refused_pose": {"rot_deg": e0.rot_deg, "trans_m": e0.trans_m, "inliers": first.inliers},
            "second_look": second.map(|e| json!({"rot_deg": e.rot_deg, "trans_m": e.trans_m, "inliers": g.inliers, "confidence": g.confidence})),
            "second_look_outcome": g.outcome.no_pose().map_or("published".to_string(), |n| n.to_string()),
        }));
    }
    eprintln!();
    let report = json!({
        "frames": frames.len(), "every": every, "refused": refused, "second_looks": looked,
        "published": published, "right": right, "wrong": wrong, "within_1.5deg_5cm": fine, "refused_frames": rows,
    });
    std::fs::write(&out, serde_json::to_string_pretty(&report)? + "\n")?;
    println!(
        "{}",
        serde_json::to_string_pretty(
            &json!({"frames": frames.len(), "refused": refused, "second_looks": looked, "published": published, "right": right, "wrong": wrong, "within_1.5deg_5cm": fine})
        )?
    );
    Ok(())
}
