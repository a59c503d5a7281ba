//! `--poses-format` of `replay`: the estimated trajectory in the format other tools read.
//! - `plumb`: `name tx ty tz qx qy qz qw`, camera-to-world (the original `--poses-out` format);
//! - `tum`: `timestamp tx ty tz qx qy qz qw`, camera-to-world, as TUM RGB-D's evaluation tools
//!   read it (the dataset's timestamps when it has them, else the frame index);
//! - `colmap`: an `images.txt` (`IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME` then an empty
//!   points line), world-to-camera as COLMAP stores poses, camera 1, the colour file's name.

use plumb_dataset::Frame;
use plumb_geometry::Pose;
use plumb_geometry::pose::pose_to_tum;

pub use plumb_report::PosesFormat;

/// Writing each format (the names are plumb-report's, shared with `plumb-build eval`).
pub trait PosesWriter {
    /// Lines written before the first pose.
    fn header(self) -> &'static str;
    /// The line(s) of the `index`-th frame of the replay (0-based) with its estimated pose.
    fn record(self, index: usize, frame: &Frame, pose: &Pose) -> String;
}

impl PosesWriter for PosesFormat {
    fn header(self) -> &'static str {
        match self {
            Self::Plumb => "",
            Self::Tum => "# plumb-run replay: timestamp tx ty tz qx qy qz qw (camera-to-world, metres)\n",
            Self::Colmap => "# plumb-run replay: IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME (world-to-camera), then POINTS2D (none)\n",
        }
    }

    fn record(self, index: usize, frame: &Frame, pose: &Pose) -> String {
        match self {
            Self::Plumb => {
                let [tx, ty, tz, qx, qy, qz, qw] = pose_to_tum(pose);
                format!("{} {tx:.6} {ty:.6} {tz:.6} {qx:.9} {qy:.9} {qz:.9} {qw:.9}\n", frame.name)
            }
            Self::Tum => {
                let [tx, ty, tz, qx, qy, qz, qw] = pose_to_tum(pose);
                let stamp = frame.timestamp_s.unwrap_or(index as f64);
                format!("{stamp:.6} {tx:.6} {ty:.6} {tz:.6} {qx:.9} {qy:.9} {qz:.9} {qw:.9}\n")
            }
            Self::Colmap => {
                let [tx, ty, tz, qx, qy, qz, qw] = pose_to_tum(&pose.inverse());
                let name = frame.color_path.file_name().map_or_else(|| frame.name.clone(), |n| n.to_string_lossy().into_owned());
                format!("{} {qw:.9} {qx:.9} {qy:.9} {qz:.9} {tx:.6} {ty:.6} {tz:.6} 1 {name}\n\n", index + 1)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    use super::*;

    fn frame(timestamp_s: Option<f64>) -> Frame {
        Frame { name: "frame-000007".into(), number: 7, color_path: "/d/frame-000007.color.png".into(), depth_path: None, pose_path: None, timestamp_s }
    }

    #[test]
    fn each_format_writes_the_pose_its_readers_expect() {
        let pose: Pose = Isometry3::from_parts(Translation3::new(1.0, -2.0, 0.5), UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1));
        let plumb = PosesFormat::Plumb.record(3, &frame(None), &pose);
        assert!(plumb.starts_with("frame-000007 1.000000 -2.000000 0.500000 "), "{plumb}");
        assert_eq!(PosesFormat::Tum.record(3, &frame(Some(12.25)), &pose).split(' ').next(), Some("12.250000"));
        assert_eq!(PosesFormat::Tum.record(3, &frame(None), &pose).split(' ').next(), Some("3.000000"));
        // COLMAP: world-to-camera; inverting what is written gives the camera-to-world pose back.
        let line = PosesFormat::Colmap.record(3, &frame(None), &pose);
        assert!(line.ends_with(" 1 frame-000007.color.png\n\n"), "{line}");
        let v: Vec<f64> = line.split_whitespace().skip(1).take(7).map(|s| s.parse().unwrap()).collect();
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(v[0], v[1], v[2], v[3]));
        let back = Isometry3::from_parts(Translation3::new(v[4], v[5], v[6]), q).inverse();
        assert!((back.translation.vector - pose.translation.vector).norm() < 1e-5);
        assert!(back.rotation.angle_to(&pose.rotation) < 1e-6);
    }
}
