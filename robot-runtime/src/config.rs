//! The runtime configuration (configs/runtime.toml mirrors these defaults). A file names only
//! what differs from them. Loading is strict: an unknown key or table anywhere is an error naming
//! its dotted key (a typo cannot silently keep a default), and every value is validated by the
//! option structs' own `validate()` (the rules their solvers apply) before anything runs.

use std::fmt;
use std::path::{Path, PathBuf};

use plumb_hgvl::HgvlOptions;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeConfig {
    /// The precision fix.
    pub hgvl: HgvlOptions,
    /// The continuous pose (scene coordinate regression).
    pub scr: plumb_scr::ScrOptions,
    /// The live service (`plumb-run serve` and its companions).
    pub serve: crate::live::options::ServeOptions,
    /// Map points tracked between guided fixes (plumb-track), for the continuous pose.
    pub track: plumb_track::TrackOptions,
}

/// Why a runtime config file was refused; one line naming the file (and the key).
#[derive(Debug)]
pub enum ConfigLoadError {
    /// The file cannot be read.
    Read { path: PathBuf, source: std::io::Error },
    /// The file is not TOML.
    Syntax { path: PathBuf, line: Option<usize>, message: String },
    /// A key the settings do not have, or a value of the wrong type, at dotted `key`.
    Key { path: PathBuf, key: String, message: String },
    /// A value outside its range.
    Range { path: PathBuf, error: plumb_geometry::OptionError },
}

impl fmt::Display for ConfigLoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Read { path, source } => write!(f, "{}: cannot read the config: {source}", path.display()),
            Self::Syntax { path, line: Some(line), message } => write!(f, "{}:{line}: {message}", path.display()),
            Self::Syntax { path, line: None, message } => write!(f, "{}: {message}", path.display()),
            Self::Key { path, key, message } => write!(f, "{}: {key}: {message}", path.display()),
            Self::Range { path, error } => write!(f, "{}: {error}", path.display()),
        }
    }
}

impl std::error::Error for ConfigLoadError {}

impl RuntimeConfig {
    /// Defaults, or the file's settings over them, validated.
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigLoadError> {
        let Some(path) = path else { return Ok(Self::default()) };
        // Never open a FIFO (it would block) or read a folder: say what is there instead.
        match std::fs::metadata(path) {
            Ok(md) if !md.is_file() => {
                let kind = if md.is_dir() { "a directory" } else { "not a regular file" };
                let source = std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("is {kind}"));
                return Err(ConfigLoadError::Read { path: path.to_path_buf(), source });
            }
            _ => {}
        }
        let text = std::fs::read_to_string(path).map_err(|source| ConfigLoadError::Read { path: path.to_path_buf(), source })?;
        Self::from_toml(&text).map_err(|e| e.at(path))
    }

    /// The settings of a config file's text (errors carry an empty path until [`Self::load`] sets it).
    pub fn from_toml(text: &str) -> Result<Self, ConfigLoadError> {
        let nowhere = PathBuf::new;
        let file: toml::Table = toml::from_str(text).map_err(|e| ConfigLoadError::Syntax {
            path: nowhere(),
            line: e.span().map(|s| text[..s.start.min(text.len())].lines().count().max(1)),
            message: e.message().trim().to_string(),
        })?;
        // Merge over the serialised defaults rather than deserialising the file alone: a partial
        // nested table (say `[hgvl.pnp]` with one key) must keep HGVL's defaults for the rest,
        // not the nested type's own (plumb-geometry's generic PnP defaults).
        let defaults = toml::Table::try_from(Self::default()).expect("the defaults serialise");
        // Each key of the file on its own over the defaults first, so an unknown key or a
        // wrongly typed value is reported with its dotted key (serde's message names only the
        // last segment, and the merged value has no positions).
        let mut leaves = Vec::new();
        leaf_paths(&file, &mut Vec::new(), &mut leaves);
        for (key, value) in leaves {
            let mut one = defaults.clone();
            merge(&mut one, nested(&key, value));
            if let Err(e) = toml::Value::Table(one).try_into::<Self>() {
                let message = e.message().trim().to_string();
                // "unknown field `pnpp`": the key ends at the unknown segment.
                let unknown = message.strip_prefix("unknown field `").and_then(|r| r.split('`').next());
                let end = unknown.and_then(|u| key.iter().position(|k| k == u)).map_or(key.len(), |i| i + 1);
                return Err(ConfigLoadError::Key { path: nowhere(), key: key[..end].join("."), message });
            }
        }
        let mut merged = defaults;
        merge(&mut merged, file);
        let cfg: Self = toml::Value::Table(merged).try_into().map_err(|e: toml::de::Error| ConfigLoadError::Syntax {
            path: nowhere(),
            line: None,
            message: e.message().trim().to_string(),
        })?;
        cfg.validate().map_err(|error| ConfigLoadError::Range { path: nowhere(), error })?;
        Ok(cfg)
    }

    /// Every value within its range (dotted keys from the file's root: `hgvl.pnp.max_reproj_px`).
    pub fn validate(&self) -> Result<(), plumb_geometry::OptionError> {
        self.hgvl.validate().map_err(|e| e.under("hgvl"))?;
        self.scr.validate().map_err(|e| e.under("scr"))?;
        self.serve.validate().map_err(|e| e.under("serve"))?;
        self.track.validate().map_err(|e| e.under("track"))?;
        // The tracks are seeded and renewed by the guided localisation.
        if self.track.enabled && !self.hgvl.guided.refine_scr {
            return Err(plumb_geometry::OptionError::new("track.enabled", true, "needs hgvl.guided.refine_scr = true (the guided fixes seed the tracks)"));
        }
        Ok(())
    }
}

impl ConfigLoadError {
    fn at(mut self, file: &Path) -> Self {
        match &mut self {
            Self::Read { path, .. } | Self::Syntax { path, .. } | Self::Key { path, .. } | Self::Range { path, .. } => *path = file.to_path_buf(),
        }
        self
    }
}

/// Every value's dotted path (empty tables count as values, so `[hgvll]` alone is seen).
fn leaf_paths(t: &toml::Table, prefix: &mut Vec<String>, out: &mut Vec<(Vec<String>, toml::Value)>) {
    for (k, v) in t {
        prefix.push(k.clone());
        match v {
            toml::Value::Table(inner) if !inner.is_empty() => leaf_paths(inner, prefix, out),
            _ => out.push((prefix.clone(), v.clone())),
        }
        prefix.pop();
    }
}

/// `value` at `path` in otherwise empty tables.
fn nested(path: &[String], value: toml::Value) -> toml::Table {
    let mut v = value;
    for k in path.iter().rev() {
        let mut t = toml::Table::new();
        t.insert(k.clone(), v);
        v = toml::Value::Table(t);
    }
    match v {
        toml::Value::Table(t) => t,
        _ => toml::Table::new(),
    }
}

/// `over`'s keys replace `base`'s, tables recursively.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_runtime_toml_is_exactly_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/runtime.toml");
        let cfg = RuntimeConfig::load(Some(&path)).unwrap();
        assert_eq!(cfg, RuntimeConfig::default(), "configs/runtime.toml differs from the typed defaults");
        // And it names every key, so it documents them all.
        let file: toml::Table = toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let defaults = toml::Table::try_from(RuntimeConfig::default()).unwrap();
        fn keys(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
            for (k, v) in t {
                let name = format!("{prefix}{k}");
                match v {
                    toml::Value::Table(inner) => keys(inner, &format!("{name}."), out),
                    _ => out.push(name),
                }
            }
        }
        let (mut want, mut have) = (Vec::new(), Vec::new());
        keys(&defaults, "", &mut want);
        keys(&file, "", &mut have);
        let missing: Vec<_> = want.iter().filter(|k| !have.contains(k)).collect();
        assert!(missing.is_empty(), "runtime.toml lacks {missing:?}");
    }

    #[test]
    fn a_partial_table_keeps_the_runtime_defaults_for_the_rest() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.toml");
        std::fs::write(&p, "[hgvl.pnp]\nmax_reproj_px = 4.5\n").unwrap();
        let cfg = RuntimeConfig::load(Some(&p)).unwrap();
        let d = RuntimeConfig::default();
        assert_eq!(cfg.hgvl.pnp.max_reproj_px, 4.5);
        assert_eq!(cfg.hgvl.pnp.min_inliers, d.hgvl.pnp.min_inliers, "not plumb-geometry's generic default");
        assert_eq!(cfg.hgvl.pnp.ransac, d.hgvl.pnp.ransac);
    }

    #[test]
    fn a_typo_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.toml");
        std::fs::write(&p, "[hgvl.retrieval]\nkk = 3\n").unwrap();
        let e = RuntimeConfig::load(Some(&p)).unwrap_err().to_string();
        assert!(e.contains("r.toml") && e.contains("kk"), "{e}");
        std::fs::write(&p, "[hgvl.retrieval]\nk = 0\n").unwrap();
        let e = RuntimeConfig::load(Some(&p)).unwrap_err().to_string();
        assert!(e.contains("r.toml: hgvl.retrieval.k = 0 is out of range: must be 1..="), "{e}");
    }

    fn shipped() -> (PathBuf, toml::Table) {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/runtime.toml");
        let file = toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        (path, file)
    }

    /// Every table path and every key path of `t` (tables first in each table).
    fn paths(t: &toml::Table, prefix: &[String], tables: &mut Vec<Vec<String>>, keys: &mut Vec<Vec<String>>) {
        for (k, v) in t {
            let mut p = prefix.to_vec();
            p.push(k.clone());
            match v {
                toml::Value::Table(inner) => {
                    tables.push(p.clone());
                    paths(inner, &p, tables, keys);
                }
                _ => keys.push(p),
            }
        }
    }

    fn get_mut<'a>(t: &'a mut toml::Table, path: &[String]) -> &'a mut toml::Table {
        path.iter().fold(t, |t, k| t.get_mut(k).and_then(|v| v.as_table_mut()).expect("a table"))
    }

    fn load_text(dir: &Path, text: &str) -> Result<RuntimeConfig, ConfigLoadError> {
        let p = dir.join("robot.toml");
        std::fs::write(&p, text).unwrap();
        RuntimeConfig::load(Some(&p))
    }

    #[test]
    fn every_misspelt_key_and_table_of_runtime_toml_is_refused_by_its_dotted_name() {
        let dir = tempfile::tempdir().unwrap();
        let (_, file) = shipped();
        let (mut tables, mut keys) = (Vec::new(), Vec::new());
        paths(&file, &[], &mut tables, &mut keys);
        assert!(keys.len() > 50 && tables.len() > 10, "{} keys, {} tables", keys.len(), tables.len());
        // The shipped file itself loads.
        load_text(dir.path(), &toml::to_string(&file).unwrap()).unwrap();
        for path in keys.iter().chain(&tables) {
            // A typo of the last segment (a letter dropped, or doubled for one-letter names).
            let last = path.last().unwrap();
            let typo = if last.len() > 1 { last[..last.len() - 1].to_string() } else { format!("{last}{last}") };
            let mut t = file.clone();
            let parent = get_mut(&mut t, &path[..path.len() - 1]);
            let v = parent.remove(last).unwrap();
            parent.insert(typo.clone(), v);
            let e = load_text(dir.path(), &toml::to_string(&t).unwrap()).expect_err(&format!("{} -> {typo} loaded", path.join("."))).to_string();
            let mut want = path[..path.len() - 1].to_vec();
            want.push(typo);
            let want = want.join(".");
            assert!(e.starts_with(&format!("{}: {want}: unknown field", dir.path().join("robot.toml").display())), "{want}: {e}");
            assert!(!e.contains('\n'), "one line: {e}");
        }
        // A misspelt top-level table, and a misspelt nested table, alone in a file.
        let e = load_text(dir.path(), "[hgvll]\nmatcher = \"nn\"\n").unwrap_err().to_string();
        assert!(e.contains("robot.toml: hgvll: unknown field `hgvll`"), "{e}");
        let e = load_text(dir.path(), "[hgvl.pnp.ransacc]\nseed = 3\n").unwrap_err().to_string();
        assert!(e.contains("robot.toml: hgvl.pnp.ransacc: unknown field"), "{e}");
        // The D2: a typo of min_inliers.
        let e = load_text(dir.path(), "[hgvl.pnp]\nmin_inlier = 200\n").unwrap_err().to_string();
        assert!(e.contains("hgvl.pnp.min_inlier: unknown field `min_inlier`, expected"), "{e}");
        // A wrong type names its key too.
        let e = load_text(dir.path(), "[scr.ransac]\nhypotheses = 1e11\n").unwrap_err().to_string();
        assert!(e.contains("robot.toml: scr.ransac.hypotheses: invalid type"), "{e}");
        let e = load_text(dir.path(), "[hgvl\n").unwrap_err().to_string();
        assert!(e.starts_with(&format!("{}:1: ", dir.path().join("robot.toml").display())), "{e}");
    }

    #[test]
    fn every_numeric_key_out_of_range_is_refused_by_its_dotted_name_and_range() {
        let dir = tempfile::tempdir().unwrap();
        let (_, file) = shipped();
        let (mut tables, mut keys) = (Vec::new(), Vec::new());
        paths(&file, &[], &mut tables, &mut keys);
        let mut checked = 0;
        for path in &keys {
            let name = path.join(".");
            let parent = get_mut(&mut file.clone(), &path[..path.len() - 1]).clone();
            let bad: Vec<toml::Value> = match &parent[path.last().unwrap()] {
                // Every seed is a seed.
                toml::Value::Integer(_) if path.last().unwrap() == "seed" => continue,
                toml::Value::Integer(_) => vec![toml::Value::Integer(1_000_000_000_000)],
                toml::Value::Float(_) => vec![toml::Value::Float(f64::NAN), toml::Value::Float(f64::INFINITY), toml::Value::Float(1e30)],
                _ => continue,
            };
            for v in bad {
                let mut t = file.clone();
                get_mut(&mut t, &path[..path.len() - 1]).insert(path.last().unwrap().clone(), v.clone());
                let e = load_text(dir.path(), &toml::to_string(&t).unwrap()).expect_err(&format!("{name} = {v} loaded")).to_string();
                assert!(e.contains(&format!("robot.toml: {name} = ")) && e.contains("is out of range: must be"), "{name} = {v}: {e}");
            }
            checked += 1;
        }
        assert!(checked > 40, "{checked} numeric keys");
        // The cases, each naming the key and the range.
        for (text, want) in [
            ("[hgvl.pnp]\nmax_reproj_px = 0.0", "hgvl.pnp.max_reproj_px = 0 is out of range: must be finite, in (0, 10000]"),
            ("[hgvl.pnp.ransac]\nsuccess_prob = 0.0", "hgvl.pnp.ransac.success_prob = 0 is out of range: must be in (0, 1)"),
            ("[hgvl.pnp.ransac]\nsuccess_prob = 1.0", "hgvl.pnp.ransac.success_prob = 1 is out of range"),
            ("[hgvl.triangulation]\nmax_reproj_px = nan", "hgvl.triangulation.max_reproj_px = NaN is out of range"),
            (
                "[hgvl.pnp.ransac]\nmin_iterations = 500\nmax_iterations = 100",
                "hgvl.pnp.ransac.min_iterations = 500 is out of range: must be 0..=max_iterations (100)",
            ),
            (
                "[hgvl.pnp.ransac]\nmode = \"fixed\"\nfixed_iterations = 100000000000",
                "hgvl.pnp.ransac.fixed_iterations = 100000000000 is out of range: must be 1..=1000000",
            ),
            ("[hgvl.retrieval]\nk = 1000000000000", "hgvl.retrieval.k = 1000000000000 is out of range: must be 1..=10000"),
            ("[scr.ransac]\nhypotheses = 100000000000", "scr.ransac.hypotheses = 100000000000 is out of range: must be 1..=16384"),
            ("[scr.session]\nintra_threads = 512", "scr.session.intra_threads = 512 is out of range: must be 1..=64"),
            ("[hgvl.session]\nintra_threads = 0", "hgvl.session.intra_threads = 0 is out of range: must be 1..=64"),
            ("[hgvl.nn]\nratio = 0.0", "hgvl.nn.ratio = 0 is out of range"),
            ("[scr.ransac]\nmax_draws = 10", "scr.ransac.max_draws = 10 is out of range: must be hypotheses (64)..=262144"),
        ] {
            let e = load_text(dir.path(), text).expect_err(text).to_string();
            assert!(e.contains(&format!("robot.toml: {want}")), "{text}: {e}");
        }
    }
}
