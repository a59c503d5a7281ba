//! Stage 4: the site's retrieval model and one global descriptor per reference view. VLAD
//! vocabulary by k-means on a spread sample of the keyframes' ALIKED descriptors, PCA whitening
//! fitted on the keyframes' VLADs, then VLAD + PCA per view (renders included). Cached by the
//! view stages' keys + its settings.
//!
//! The model is learnt from the keyframes alone: renders add viewpoints, not a new site, and a
//! vocabulary that spends words on rendered texture describes the keyframes more coarsely. So a
//! bundle with renders keeps the model (and the keyframes' descriptors) of the same build
//! without them, and what renders change is only what they add.

use std::path::PathBuf;

use plumb_retrieval::{Pca, VladModel, kmeans, vlad};

use super::cache::{Key, KeyBuilder, read_usable, write_entry};
use super::config::RetrievalStage;
use super::view_file::ViewData;
use super::{StageContext, StageOutcome};

/// What this stage reads from the build configuration: `[retrieval]` (its cache key hashes all of it).
pub type Config = RetrievalStage;

pub struct GlobalIndex {
    pub model: VladModel,
    /// Row-major, one unit vector of `model.output_dim()` per view.
    pub descriptors: Vec<f32>,
    pub outcome: StageOutcome,
}

/// The stage's cache key: its slice and the view stages' keys (which fix the views and their order).
pub fn key(cfg: &Config, views: &[Key]) -> Key {
    let mut kb = KeyBuilder::new("retrieval", 3).config(cfg);
    for k in views {
        kb = kb.key(*k);
    }
    kb.finish()
}

/// `view_files`: every reference view, in bundle order; the model is learnt from the first
/// `keyframes` of them (the keyframes).
pub fn run(cfg: &Config, view_files: &[PathBuf], keyframes: usize, views: &[Key], ctx: &StageContext) -> anyhow::Result<GlobalIndex> {
    let log = ctx.log;
    let dir = ctx.cache.stage_dir("retrieval", key(cfg, views))?;
    let (model_path, desc_path) = (dir.join("model.pvld"), dir.join("global.f32"));
    // Both files are checked (each damaged one is reported), then their sizes against each other.
    let model = read_usable(&model_path, log, |b| Ok(VladModel::from_bytes(b)?));
    let rows = read_usable(&desc_path, log, |b| Ok(plumb_retrieval::decode_rows(b, plumb_retrieval::Encoding::F32)?));
    if let (Some(model), Some(descriptors)) = (model, rows) {
        if descriptors.len() == view_files.len() * model.output_dim() {
            return Ok(GlobalIndex { model, descriptors, outcome: StageOutcome::Cached });
        }
        log.warn(format!("{}: damaged build-cache entry (does not fit the views); recomputing it", desc_path.display()));
    }

    let training = &view_files[..keyframes.min(view_files.len())];
    // Pass 1: count, then take every s-th keyframe descriptor for the vocabulary.
    let mut total = 0usize;
    let mut dim = 0usize;
    for f in training {
        let v = ViewData::read(f)?;
        total += v.keypoints.len();
        dim = dim.max(v.dim);
    }
    anyhow::ensure!(dim > 0 && total > 0, "no keypoints with 3D points in any keyframe: nothing to build retrieval from");
    let stride = total.div_ceil(cfg.vocabulary.max_samples.max(1)).max(1);
    let mut sample = Vec::with_capacity((total / stride + 1) * dim);
    let mut idx = 0usize;
    for f in training {
        let v = ViewData::read(f)?;
        for row in v.descriptors.chunks_exact(dim) {
            if idx.is_multiple_of(stride) {
                sample.extend_from_slice(row);
            }
            idx += 1;
        }
    }
    log.line(format!("retrieval: vocabulary of {} words from {} of {total} descriptors", cfg.vocabulary.clusters, sample.len() / dim));
    let vocabulary = kmeans::train(&sample, dim, &cfg.vocabulary)?;
    drop(sample);

    // Pass 2: VLAD of an evenly spread sample of keyframes, PCA fitted on them (memory: the
    // sample, not every view's VLAD, which is clusters x 128 floats each).
    let in_dim = vocabulary.centroids.len();
    let n = training.len();
    let m = cfg.pca.max_samples.clamp(2, n.max(2)).min(n);
    let mut vlads = Vec::with_capacity(m * in_dim);
    for j in 0..m {
        let v = ViewData::read(&training[j * n / m])?;
        vlads.extend(vlad::aggregate(&vocabulary, &v.descriptors)?);
    }
    let pca = Pca::fit(&vlads, in_dim, &cfg.pca)?;
    drop(vlads);
    log.line(format!("retrieval: PCA {in_dim} -> {} (rank {}, from {m} keyframes), whitened: {}", pca.output_dim, pca.rank, cfg.pca.whiten));
    let model = VladModel { vocabulary, pca, whitened: cfg.pca.whiten };

    // Pass 3: every view's global descriptor, streamed.
    let bar = log.bar(view_files.len() as u64, "retrieval: VLAD + PCA per view");
    let mut descriptors = Vec::with_capacity(view_files.len() * model.output_dim());
    for f in view_files {
        let v = ViewData::read(f)?;
        descriptors.extend(model.describe(&v.descriptors)?);
        bar.inc(1);
    }
    bar.finish_and_clear();
    write_entry(&desc_path, &plumb_retrieval::encode_rows(&descriptors, plumb_retrieval::Encoding::F32))?;
    write_entry(&model_path, &model.to_bytes())?;
    Ok(GlobalIndex { model, descriptors, outcome: StageOutcome::Computed })
}
