//! The build cache: one folder per stage result, named by a hash of everything that stage's
//! output depends on (inputs, upstream keys, its configuration, a per-stage code version).
//! Files inside are written to a temporary name and renamed, so an interrupted build leaves
//! only complete files, and the next run picks up where it stopped.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;
use xxhash_rust::xxh3::Xxh3;

/// A stage's identity: the hash of what it depends on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Key(pub u128);

impl Key {
    pub fn hex(&self) -> String {
        format!("{:032x}", self.0)
    }
}

/// Builds a [`Key`] from parts.
pub struct KeyBuilder(Xxh3);

impl KeyBuilder {
    pub fn new(stage: &str, version: u32) -> Self {
        let mut h = Xxh3::new();
        h.update(stage.as_bytes());
        h.update(&version.to_le_bytes());
        Self(h)
    }
    pub fn key(mut self, k: Key) -> Self {
        self.0.update(&k.0.to_le_bytes());
        self
    }
    pub fn bytes(mut self, b: &[u8]) -> Self {
        self.0.update(&(b.len() as u64).to_le_bytes());
        self.0.update(b);
        self
    }
    /// Hashes a configuration through its JSON form (field order is the struct's).
    pub fn config<T: Serialize>(self, c: &T) -> Self {
        let json = serde_json::to_vec(c).expect("configs serialise");
        self.bytes(&json)
    }
    /// Hashes a file's name and contents.
    pub fn file(self, path: &Path) -> anyhow::Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("{}", path.display()))?;
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        Ok(self.bytes(name.as_bytes()).bytes(&bytes))
    }
    pub fn finish(self) -> Key {
        Key(self.0.digest128())
    }
}

/// The cache root, or none when caching is off (stages then use a temporary folder).
pub struct Cache {
    root: PathBuf,
    _temp: Option<tempfile::TempDir>,
}

impl Cache {
    pub fn open(dir: Option<&Path>, enabled: bool) -> anyhow::Result<Self> {
        if !enabled {
            let t = tempfile::tempdir().context("creating a temporary build folder")?;
            return Ok(Self { root: t.path().to_path_buf(), _temp: Some(t) });
        }
        let root = match dir {
            Some(d) => d.to_path_buf(),
            None => plumb_features::locate::cache_dir().join("build-cache"),
        };
        std::fs::create_dir_all(&root).with_context(|| format!("{}: cannot create the build cache", root.display()))?;
        Ok(Self { root, _temp: None })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The folder of one stage result (created).
    pub fn stage_dir(&self, stage: &str, key: Key) -> anyhow::Result<PathBuf> {
        let d = self.root.join(format!("{stage}-{}", &key.hex()[..20]));
        std::fs::create_dir_all(&d).with_context(|| format!("{}", d.display()))?;
        Ok(d)
    }
}

/// Writes `bytes` to `path` through a temporary file and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    let mut f = std::fs::File::create(&tmp).with_context(|| format!("{}", tmp.display()))?;
    f.write_all(bytes).with_context(|| format!("{}", tmp.display()))?;
    drop(f);
    std::fs::rename(&tmp, path).with_context(|| format!("{}", path.display()))?;
    Ok(())
}
