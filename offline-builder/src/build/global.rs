//! Stage 4: the site's retrieval model and one global descriptor per reference view. VLAD
//! vocabulary by k-means on a spread sample of the views' ALIKED descriptors, VLAD per view,
//! PCA whitening fitted on the views' VLADs. Cached by the view stages' keys + its settings.

use std::path::PathBuf;

use anyhow::Context;
use plumb_retrieval::{Pca, VladModel, kmeans, vlad};

use super::cache::{Cache, Key, KeyBuilder, write_atomic};
use super::config::BuildConfig;
use super::view_file::ViewData;
use super::{Log, StageOutcome};

pub struct GlobalIndex {
    pub model: VladModel,
    /// Row-major, one unit vector of `model.output_dim()` per view.
    pub descriptors: Vec<f32>,
    pub outcome: StageOutcome,
}

pub fn run(view_files: &[PathBuf], upstream: &[Key], cfg: &BuildConfig, cache: &Cache, log: &Log) -> anyhow::Result<GlobalIndex> {
    let mut kb = KeyBuilder::new("retrieval", 1).config(&cfg.retrieval);
    for k in upstream {
        kb = kb.key(*k);
    }
    kb = kb.bytes(&(view_files.len() as u64).to_le_bytes());
    let key = kb.finish();
    let dir = cache.stage_dir("retrieval", key)?;
    let (model_path, desc_path) = (dir.join("model.pvld"), dir.join("global.f32"));
    if model_path.is_file() && desc_path.is_file() {
        let model = VladModel::from_bytes(&std::fs::read(&model_path)?).with_context(|| format!("{}", model_path.display()))?;
        let descriptors = plumb_retrieval::decode_rows(&std::fs::read(&desc_path)?, plumb_retrieval::Encoding::F32)?;
        anyhow::ensure!(descriptors.len() == view_files.len() * model.output_dim(), "{}: damaged build-cache file", desc_path.display());
        return Ok(GlobalIndex { model, descriptors, outcome: StageOutcome::Cached });
    }

    // Pass 1: count, then take every s-th descriptor for the vocabulary.
    let mut total = 0usize;
    let mut dim = 0usize;
    for f in view_files {
        let v = ViewData::read(f)?;
        total += v.keypoints.len();
        dim = dim.max(v.dim);
    }
    anyhow::ensure!(dim > 0 && total > 0, "no keypoints with 3D points in any view: nothing to build retrieval from");
    let stride = total.div_ceil(cfg.retrieval.vocabulary.max_samples.max(1)).max(1);
    let mut sample = Vec::with_capacity((total / stride + 1) * dim);
    let mut idx = 0usize;
    for f in view_files {
        let v = ViewData::read(f)?;
        for row in v.descriptors.chunks_exact(dim) {
            if idx.is_multiple_of(stride) {
                sample.extend_from_slice(row);
            }
            idx += 1;
        }
    }
    log.line(format!("retrieval: vocabulary of {} words from {} of {total} descriptors", cfg.retrieval.vocabulary.clusters, sample.len() / dim));
    let vocabulary = kmeans::train(&sample, dim, &cfg.retrieval.vocabulary)?;
    drop(sample);

    // Pass 2: VLAD of an evenly spread sample of views, PCA fitted on them (memory: the sample,
    // not every view's VLAD, which is clusters x 128 floats each).
    let in_dim = vocabulary.centroids.len();
    let n = view_files.len();
    let m = cfg.retrieval.pca.max_samples.clamp(2, n.max(2)).min(n);
    let mut vlads = Vec::with_capacity(m * in_dim);
    for j in 0..m {
        let v = ViewData::read(&view_files[j * n / m])?;
        vlads.extend(vlad::aggregate(&vocabulary, &v.descriptors)?);
    }
    let pca = Pca::fit(&vlads, in_dim, &cfg.retrieval.pca)?;
    drop(vlads);
    log.line(format!("retrieval: PCA {in_dim} -> {} (rank {}, from {m} views), whitened: {}", pca.output_dim, pca.rank, cfg.retrieval.pca.whiten));
    let model = VladModel { vocabulary, pca, whitened: cfg.retrieval.pca.whiten };

    // Pass 3: every view's global descriptor, streamed.
    let bar = log.bar(n as u64, "retrieval: VLAD + PCA per view");
    let mut descriptors = Vec::with_capacity(n * model.output_dim());
    for f in view_files {
        let v = ViewData::read(f)?;
        descriptors.extend(model.describe(&v.descriptors)?);
        bar.inc(1);
    }
    bar.finish_and_clear();
    write_atomic(&desc_path, &plumb_retrieval::encode_rows(&descriptors, plumb_retrieval::Encoding::F32))?;
    write_atomic(&model_path, &model.to_bytes())?;
    Ok(GlobalIndex { model, descriptors, outcome: StageOutcome::Computed })
}
