//! Test fixtures shared by the runtime's unit tests.

use std::sync::Arc;

use plumb_bundle::{BundleWriter, Metadata, ScrNormalisation, SectionKind, contract};
use plumb_model_export::onnx::{Attr, Dim, Elem, Graph};

use super::SharedMap;

/// A random 1x1-conv head `192 -> 16 -> 3` (RANSAC needs something, not a good pose).
fn head_bytes() -> Vec<u8> {
    let dim = 192;
    let mut g = Graph::new();
    let x = g.input("features", Elem::F32, vec![Dim::Fixed(1), Dim::Fixed(dim), Dim::Named("h"), Dim::Named("w")]);
    let w1: Vec<f32> = (0..16 * dim as usize).map(|i| ((i * 7919 % 1000) as f32 / 1000.0 - 0.5) * 0.2).collect();
    let w1 = g.f32s("w1", &[16, dim as usize, 1, 1], &w1);
    let b1 = g.f32s("b1", &[16], &[0.01; 16]);
    let h = g.op("Conv", &[&x, &w1, &b1], vec![("kernel_shape", Attr::Ints(vec![1, 1]))]);
    let h = g.op("Relu", &[&h], vec![]);
    let w2: Vec<f32> = (0..3 * 16).map(|i| ((i * 104729 % 1000) as f32 / 1000.0 - 0.5) * 0.1).collect();
    let w2 = g.f32s("w2", &[3, 16, 1, 1], &w2);
    let b2 = g.f32s("b2", &[3], &[0.0, 0.0, 3.0]);
    let y = g.op("Conv", &[&h, &w2, &b2], vec![("kernel_shape", Attr::Ints(vec![1, 1]))]);
    g.output("coords", &y, Elem::F32, vec![Dim::Fixed(1), Dim::Fixed(3), Dim::Named("h"), Dim::Named("w")]);
    g.to_model_bytes("test-head", "")
}

pub fn scr_map(dir: &std::path::Path) -> SharedMap {
    let encoder = std::fs::read(plumb_features::locate::model_file("aliked-n16.backbone.onnx").expect("make setup provisions the backbone")).unwrap();
    let head = head_bytes();
    let norm = ScrNormalisation { centre: [0.0; 3], scale: 1.0, input_width: 480, input_height: 270, stride: 8, reserved: 0 };
    let path = dir.join("scr.plumb");
    let mut w = BundleWriter::create(&path).unwrap();
    w.add_section(SectionKind::NeuralModel, contract::SCR_ENCODER, 1, encoder.len() as u64, &encoder).unwrap();
    w.add_section(SectionKind::ScrHead, contract::SCR_HEAD, 1, head.len() as u64, &head).unwrap();
    w.add_records(SectionKind::ScrNormalisation, contract::SCR_NORMALISATION, &[norm]).unwrap();
    w.add_metadata(&Metadata::new("test", "0")).unwrap();
    w.finish().unwrap();
    Arc::new(plumb_bundle::Bundle::load(&path).unwrap())
}
