//! TUM RGB-D sequences: `rgb.txt`, `depth.txt` (`timestamp path` lines), `groundtruth.txt`
//! (`timestamp tx ty tz qx qy qz qw`, camera-to-world, OpenCV camera axes), `rgb/`, `depth/`.
//!
//! Each colour frame is associated with the nearest depth image and ground-truth pose by
//! timestamp within `max_dt`; frames without a match are skipped and counted. Depth PNGs are
//! copied unchanged with `depth.units_per_metre = 5000`. The intrinsics are not in the files:
//! `--intrinsics` or a `camera.txt` in the sequence folder (`fx fy cx cy [k1 k2 p1 p2 k3]`).

use std::path::Path;

use plumb_geometry::{Pinhole, Pose, pose::pose_from_tum};

use super::{ImportError, Source, SourceFrame, fields, number, read_text};

/// Depth PNG units per metre of TUM RGB-D.
pub const DEPTH_UNITS_PER_METRE: f64 = 5000.0;

/// Reads a TUM sequence folder.
pub fn read(src: &Path, max_dt: f64, intrinsics: Option<(Pinhole, Option<[f64; 5]>)>) -> Result<Source, ImportError> {
    let ((pinhole, distortion), camera_from) = match intrinsics {
        Some(k) => (k, "--intrinsics".to_string()),
        None => (read_camera_txt(src)?, src.join("camera.txt").display().to_string()),
    };
    let rgb_path = src.join("rgb.txt");
    let rgb = read_list(&rgb_path)?;
    let depth_path = src.join("depth.txt");
    let depth = if depth_path.exists() { Some(read_list(&depth_path)?) } else { None };
    let gt_path = src.join("groundtruth.txt");
    let gt = if gt_path.exists() { Some(read_groundtruth(&gt_path)?) } else { None };

    let depth_t: Option<Vec<f64>> = depth.as_ref().map(|d| d.iter().map(|e| e.0).collect());
    let gt_t: Option<Vec<f64>> = gt.as_ref().map(|g| g.iter().map(|e| e.0).collect());
    let (mut no_depth, mut no_gt) = (0usize, 0usize);
    let mut frames = Vec::new();
    // A listed file that is not there is named with its list's line.
    let existing = |list: &Path, file: &str, line: usize| {
        let p = src.join(file);
        if p.is_file() { Ok(p) } else { Err(ImportError::at(list, line, format!("{} is missing", p.display()))) }
    };
    for (t, file, line) in &rgb {
        let d = match (&depth, &depth_t) {
            (Some(list), Some(ts)) => match nearest(ts, *t, max_dt) {
                Some(i) => Some(existing(&depth_path, &list[i].1, list[i].2)?),
                None => {
                    no_depth += 1;
                    continue;
                }
            },
            _ => None,
        };
        let pose = match (&gt, &gt_t) {
            (Some(list), Some(ts)) => match nearest(ts, *t, max_dt) {
                Some(i) => Some(list[i].1),
                None => {
                    no_gt += 1;
                    continue;
                }
            },
            _ => None,
        };
        frames.push(SourceFrame { color: existing(&rgb_path, file, *line)?, depth: d, pose, timestamp_s: Some(*t) });
    }
    let mut notes = Vec::new();
    if no_depth > 0 {
        notes.push(format!("{no_depth} of {} colour frames skipped: no depth within {max_dt} s", rgb.len()));
    }
    if no_gt > 0 {
        notes.push(format!("{no_gt} of {} colour frames skipped: no ground truth within {max_dt} s", rgb.len()));
    }
    if depth.is_none() {
        notes.push(format!("{}: absent; the dataset has no depth", depth_path.display()));
    }
    if gt.is_none() {
        notes.push(format!("{}: absent; the dataset has no poses", gt_path.display()));
    }
    Ok(Source {
        root: src.to_path_buf(),
        pinhole,
        distortion,
        depth_units_per_metre: Some(DEPTH_UNITS_PER_METRE),
        frames,
        notes,
        camera_from,
        description: format!("imported from TUM RGB-D {}", src.display()),
    })
}

/// Index of the entry of sorted `ts` nearest `t`, when within `max_dt`.
fn nearest(ts: &[f64], t: f64, max_dt: f64) -> Option<usize> {
    let i = ts.partition_point(|x| *x < t);
    let candidates = [i.checked_sub(1), (i < ts.len()).then_some(i)];
    candidates.into_iter().flatten().min_by(|a, b| (ts[*a] - t).abs().total_cmp(&(ts[*b] - t).abs())).filter(|j| (ts[*j] - t).abs() <= max_dt)
}

/// `timestamp path` lines, sorted by time.
fn read_list(path: &Path) -> Result<Vec<(f64, String, usize)>, ImportError> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let n = i + 1;
        let Some(f) = fields(line) else { continue };
        if f.len() != 2 {
            return Err(ImportError::at(path, n, format!("expected `timestamp filename`, found {} fields", f.len())));
        }
        out.push((number(path, n, f[0], "timestamp")?, f[1].to_string(), n));
    }
    sort_checked(path, &mut out, |e| (e.0, e.2))?;
    Ok(out)
}

/// `timestamp tx ty tz qx qy qz qw` lines, sorted by time.
fn read_groundtruth(path: &Path) -> Result<Vec<(f64, Pose, usize)>, ImportError> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let n = i + 1;
        let Some(f) = fields(line) else { continue };
        if f.len() != 8 {
            return Err(ImportError::at(path, n, format!("expected `timestamp tx ty tz qx qy qz qw`, found {} fields", f.len())));
        }
        let t = number(path, n, f[0], "timestamp")?;
        let mut v = [0.0; 7];
        for (k, tok) in f[1..].iter().enumerate() {
            v[k] = number(path, n, tok, "pose value")?;
        }
        let pose = pose_from_tum(&v).ok_or_else(|| ImportError::at(path, n, "zero quaternion"))?;
        out.push((t, pose, n));
    }
    sort_checked(path, &mut out, |e| (e.0, e.2))?;
    Ok(out)
}

/// Sorts by time; the same timestamp twice is an error naming the second line.
fn sort_checked<T>(path: &Path, v: &mut [T], key: impl Fn(&T) -> (f64, usize)) -> Result<(), ImportError> {
    v.sort_by(|a, b| key(a).0.total_cmp(&key(b).0));
    if let Some(w) = v.windows(2).find(|w| key(&w[0]).0 == key(&w[1]).0) {
        let (t, line) = key(&w[1]);
        return Err(ImportError::at(path, line.max(key(&w[0]).1), format!("timestamp {t} appears twice")));
    }
    Ok(())
}

/// `camera.txt`: `fx fy cx cy` and optionally `k1 k2 p1 p2 k3`, whitespace-separated.
fn read_camera_txt(src: &Path) -> Result<(Pinhole, Option<[f64; 5]>), ImportError> {
    let path = src.join("camera.txt");
    if !path.exists() {
        return Err(ImportError::file(
            src,
            "TUM RGB-D files do not hold the intrinsics: pass --intrinsics fx,fy,cx,cy[,k1,k2,p1,p2,k3] or write camera.txt (`fx fy cx cy [k1 k2 p1 p2 k3]`) in the sequence folder",
        ));
    }
    let text = read_text(&path)?;
    let mut v = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let Some(f) = fields(line) else { continue };
        for tok in f {
            v.push(number(&path, i + 1, tok, "value")?);
        }
    }
    match v.len() {
        4 => Ok((Pinhole { fx: v[0], fy: v[1], cx: v[2], cy: v[3] }, None)),
        9 => Ok((Pinhole { fx: v[0], fy: v[1], cx: v[2], cy: v[3] }, Some([v[4], v[5], v[6], v[7], v[8]]))),
        n => Err(ImportError::file(&path, format!("expected fx fy cx cy [k1 k2 p1 p2 k3] (4 or 9 numbers), found {n}"))),
    }
}
