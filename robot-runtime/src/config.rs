//! The runtime configuration (configs/runtime.toml mirrors these defaults). A file names only
//! what differs from them; unknown keys are errors so a typo cannot silently keep a default.

use std::path::Path;

use plumb_hgvl::HgvlOptions;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct RuntimeConfig {
    /// The precision fix.
    pub hgvl: HgvlOptions,
    /// The continuous pose (scene coordinate regression).
    pub scr: plumb_scr::ScrOptions,
}

impl RuntimeConfig {
    /// Defaults, or the file's settings over them.
    pub fn load(path: Option<&Path>) -> anyhow::Result<Self> {
        let Some(path) = path else { return Ok(Self::default()) };
        let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let file: toml::Table = toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.message()))?;
        // Merge over the serialised defaults rather than deserialising the file alone: a partial
        // nested table (say `[hgvl.pnp]` with one key) must keep HGVL's defaults for the rest,
        // not the nested type's own (plumb-geometry's generic PnP defaults).
        let mut merged = toml::Table::try_from(Self::default())?;
        merge(&mut merged, file);
        let cfg: Self = toml::Value::Table(merged).try_into().map_err(|e: toml::de::Error| anyhow::anyhow!("{}: {}", path.display(), e.message()))?;
        cfg.hgvl.check().map_err(|e| anyhow::anyhow!("{}: hgvl.{e}", path.display()))?;

        Ok(cfg)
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
        assert!(e.contains("k must be at least 1"), "{e}");
    }
}
