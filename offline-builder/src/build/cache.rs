//! The build cache: one folder per stage result, named by a hash of everything that stage's
//! output depends on (inputs, upstream keys, its configuration, a per-stage code version).
//! Files inside are written to a temporary name and renamed, so an interrupted build leaves
//! only complete files, and the next run picks up where it stopped. Every file carries an
//! xxh3-64 trailer checked on read: a damaged entry is recomputed (with a line saying so), never used.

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

/// Trailer of every cache file: the xxh3-64 of the payload, then this magic.
const TRAILER_MAGIC: [u8; 8] = *b"PLUMBXH3";
const TRAILER: usize = 16;

/// Writes `bytes` to `path` with a checksum trailer, through a temporary file and a rename,
/// so a cache file is either complete and checked or absent.
pub fn write_entry(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    let mut f = std::fs::File::create(&tmp).with_context(|| format!("{}", tmp.display()))?;
    f.write_all(bytes).with_context(|| format!("{}", tmp.display()))?;
    f.write_all(&xxhash_rust::xxh3::xxh3_64(bytes).to_le_bytes()).with_context(|| format!("{}", tmp.display()))?;
    f.write_all(&TRAILER_MAGIC).with_context(|| format!("{}", tmp.display()))?;
    drop(f);
    std::fs::rename(&tmp, path).with_context(|| format!("{}", path.display()))?;
    Ok(())
}

/// A cache file as read back.
#[derive(Debug)]
pub enum Entry {
    Missing,
    /// Present but not what was written (flipped bytes, truncation, no trailer): never used.
    Damaged(String),
    Ok(Vec<u8>),
}

/// Reads a file written by [`write_entry`] and checks its checksum.
pub fn read_entry(path: &Path) -> Entry {
    let mut bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Entry::Missing,
        Err(e) => return Entry::Damaged(format!("{}: {e}", path.display())),
    };
    if bytes.len() < TRAILER || bytes[bytes.len() - 8..] != TRAILER_MAGIC {
        return Entry::Damaged(format!("{}: damaged build-cache entry (no checksum trailer)", path.display()));
    }
    let n = bytes.len() - TRAILER;
    let stored = u64::from_le_bytes(bytes[n..n + 8].try_into().expect("8 bytes"));
    if xxhash_rust::xxh3::xxh3_64(&bytes[..n]) != stored {
        return Entry::Damaged(format!("{}: damaged build-cache entry (checksum mismatch)", path.display()));
    }
    bytes.truncate(n);
    Entry::Ok(bytes)
}

/// Reads a cache entry that must be there and intact (one written earlier in this build).
pub fn read_required(path: &Path) -> anyhow::Result<Vec<u8>> {
    match read_entry(path) {
        Entry::Ok(b) => Ok(b),
        Entry::Missing => anyhow::bail!("{}: build-cache entry missing", path.display()),
        Entry::Damaged(why) => anyhow::bail!("{why}; delete it to rebuild"),
    }
}

/// An entry that is usable, after `parse`; a damaged one is reported, removed and `None`.
pub fn read_usable<T>(path: &Path, log: &super::Log, parse: impl FnOnce(&[u8]) -> anyhow::Result<T>) -> Option<T> {
    let why = match read_entry(path) {
        Entry::Missing => return None,
        Entry::Ok(b) => match parse(&b) {
            Ok(v) => return Some(v),
            Err(e) => format!("{}: damaged build-cache entry ({e:#})", path.display()),
        },
        Entry::Damaged(why) => why,
    };
    log.warn(format!("{why}; recomputing it"));
    let _ = std::fs::remove_file(path);
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_round_trip_and_any_flipped_byte_is_damage() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.bin");
        write_entry(&p, b"hello cache").unwrap();
        assert!(matches!(read_entry(&p), Entry::Ok(b) if b == b"hello cache"));
        let good = std::fs::read(&p).unwrap();
        for i in 0..good.len() {
            let mut bad = good.clone();
            bad[i] ^= 0x10;
            std::fs::write(&p, &bad).unwrap();
            assert!(matches!(read_entry(&p), Entry::Damaged(_)), "flip at {i} not seen");
        }
        std::fs::write(&p, &good[..good.len() - 1]).unwrap();
        assert!(matches!(read_entry(&p), Entry::Damaged(_)));
        std::fs::remove_file(&p).unwrap();
        assert!(matches!(read_entry(&p), Entry::Missing));
    }
}
