//! Where model graphs come from: the provisioned cache folder, or bytes held in memory
//! (e.g. sections of a map bundle). Graphs are named by their path relative to the models
//! folder, e.g. `aliked-n16.dense.onnx` or `lightglue-aliked/layer_0.onnx`.

use std::collections::HashMap;

use ort::session::Session;

use crate::error::{FeaturesError, Result};
use crate::locate;
use crate::runtime::{self, SessionOptions};

/// A source of ONNX graphs.
pub trait ModelStore {
    /// Opens graph `name` as a session.
    fn session(&self, name: &str, opts: SessionOptions) -> Result<Session>;
}

/// The models folder that scripts/setup.sh provisions (see [`locate::models_dir`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct CacheStore;

impl ModelStore for CacheStore {
    fn session(&self, name: &str, opts: SessionOptions) -> Result<Session> {
        runtime::session(&locate::model_file(name)?, opts)
    }
}

/// Another models folder laid out as the cache's (e.g. a fresh export to compare against).
#[derive(Debug, Clone)]
pub struct FolderStore {
    pub root: std::path::PathBuf,
}

impl ModelStore for FolderStore {
    fn session(&self, name: &str, opts: SessionOptions) -> Result<Session> {
        runtime::session(&self.root.join(name), opts)
    }
}

/// Graphs held in memory, by name.
#[derive(Debug, Clone, Default)]
pub struct MemoryStore {
    pub graphs: HashMap<String, Vec<u8>>,
}

impl MemoryStore {
    /// Reads the named graphs from the provisioned cache (what a bundle writer packs).
    pub fn from_cache(names: &[String]) -> Result<Self> {
        let mut graphs = HashMap::new();
        for n in names {
            let p = locate::model_file(n)?;
            let bytes = std::fs::read(&p).map_err(|_| FeaturesError::ModelMissing(p.clone()))?;
            graphs.insert(n.clone(), bytes);
        }
        Ok(Self { graphs })
    }
}

impl ModelStore for MemoryStore {
    fn session(&self, name: &str, opts: SessionOptions) -> Result<Session> {
        let bytes = self.graphs.get(name).ok_or_else(|| FeaturesError::ModelMissing(format!("<memory>/{name}").into()))?;
        runtime::session_from_memory(name, bytes, opts)
    }
}
