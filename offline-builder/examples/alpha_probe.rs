// temporary diagnostic (not committed)
use plumb_geometry::{Camera, Pose};
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let g = plumb_gaussians::read_ply(std::path::Path::new(&a[1])).unwrap();
    let v: Vec<f64> = a[2].split(' ').skip(1).map(|s| s.parse().unwrap()).collect();
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(v[6], v[3], v[4], v[5]));
    let pose = Pose::from_parts(nalgebra::Translation3::new(v[0], v[1], v[2]), q);
    let cam = Camera::pinhole(480, 270, 275.0, 275.0, 239.5, 134.5);
    let rc = plumb_render::RenderCamera::from_camera(&cam, &pose).unwrap();
    let out = plumb_render::render_cpu(&g, &rc, &plumb_render::RenderOptions::default());
    let kps: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&a[3]).unwrap()).unwrap();
    let mut hist = [0usize; 6];
    for k in kps["keypoints"].as_array().unwrap() {
        let (x, y) = (k[0].as_f64().unwrap().round() as usize, k[1].as_f64().unwrap().round() as usize);
        let al = out.alpha[y.min(269) * 480 + x.min(479)];
        let b = if al < 0.5 {
            0
        } else if al < 0.8 {
            1
        } else if al < 0.9 {
            2
        } else if al < 0.95 {
            3
        } else if al < 0.99 {
            4
        } else {
            5
        };
        hist[b] += 1;
    }
    let mut img = [0usize; 6];
    for &al in &out.alpha {
        let b = if al < 0.5 {
            0
        } else if al < 0.8 {
            1
        } else if al < 0.9 {
            2
        } else if al < 0.95 {
            3
        } else if al < 0.99 {
            4
        } else {
            5
        };
        img[b] += 1;
    }
    println!("keypoints alpha <.5 <.8 <.9 <.95 <.99 >=.99: {hist:?}; pixels {img:?}");
}
