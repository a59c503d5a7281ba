//! Shared helpers of the golden tests: paths to the team kit and JSON readers.
#![allow(dead_code)]

use std::path::PathBuf;

/// The team kit (`../shared` beside the repository root).
pub fn kit() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared")
}

pub fn golden(name: &str) -> serde_json::Value {
    let p = kit().join("golden/kitchen50").join(name);
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("golden file {}: {e}", p.display()));
    serde_json::from_str(&text).expect("golden JSON")
}

pub fn image_path(name: &str) -> PathBuf {
    kit().join("data/kitchen50").join(name)
}

pub fn floats(v: &serde_json::Value) -> Vec<f32> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number") as f32).collect()
}

pub fn pairs_f32(v: &serde_json::Value) -> Vec<[f32; 2]> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|p| {
            let f = floats(p);
            [f[0], f[1]]
        })
        .collect()
}

pub fn rows_f32(v: &serde_json::Value) -> Vec<f32> {
    v.as_array().expect("array").iter().flat_map(floats).collect()
}

pub fn index_pairs(v: &serde_json::Value) -> Vec<[usize; 2]> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|p| {
            let a = p.as_array().expect("pair");
            [a[0].as_u64().expect("index") as usize, a[1].as_u64().expect("index") as usize]
        })
        .collect()
}

pub fn median(mut v: Vec<f32>) -> f32 {
    assert!(!v.is_empty());
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}
