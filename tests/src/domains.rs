//! The ROS domain table (tests/domains.toml): every test and bench that talks DDS has a
//! named entry, so no two share a domain, and `MACFN_DOMAIN_OFFSET` shifts all of them so
//! that two suite runs on one host (or a bench beside the suite) stay apart.

use std::collections::BTreeMap;

use anyhow::{bail, Context, Result};

/// The variable that shifts every id of the table.
pub const OFFSET_VAR: &str = "MACFN_DOMAIN_OFFSET";
/// The largest ROS domain id that works with the default port mapping (ENVIRONMENT.md).
pub const MAX_DOMAIN: i64 = 101;

/// One entry: `count` ids from `base`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Entry {
    pub base: i64,
    pub count: i64,
}

/// The parsed table, name -> entry.
#[derive(Debug, Clone)]
pub struct Table {
    pub entries: BTreeMap<String, Entry>,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    domains: BTreeMap<String, Raw>,
}

#[derive(serde::Deserialize)]
#[serde(untagged)]
enum Raw {
    One(i64),
    Block { base: i64, count: i64 },
}

impl Table {
    /// Parses and checks the table text: counts >= 1, ids within 0..=101, no overlaps.
    pub fn parse(text: &str) -> Result<Self> {
        let f: File = toml::from_str(text).context("tests/domains.toml")?;
        let entries: BTreeMap<String, Entry> = f
            .domains
            .into_iter()
            .map(|(k, r)| {
                let e = match r {
                    Raw::One(base) => Entry { base, count: 1 },
                    Raw::Block { base, count } => Entry { base, count },
                };
                (k, e)
            })
            .collect();
        let mut owner: BTreeMap<i64, &str> = BTreeMap::new();
        for (name, e) in &entries {
            if e.count < 1 {
                bail!("tests/domains.toml: {name} has count {} (at least 1)", e.count);
            }
            for id in e.base..e.base + e.count {
                if !(0..=MAX_DOMAIN).contains(&id) {
                    bail!("tests/domains.toml: {name} uses domain {id}, outside 0..={MAX_DOMAIN}");
                }
                if let Some(other) = owner.insert(id, name) {
                    bail!("tests/domains.toml: domain {id} is listed for both {other} and {name}");
                }
            }
        }
        Ok(Self { entries })
    }

    /// The table of this checkout.
    pub fn load() -> Result<Self> {
        let path = crate::root().join("tests/domains.toml");
        Self::parse(&std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?)
    }

    /// Id `k` of entry `name`, shifted by `offset`.
    pub fn id(&self, name: &str, k: i64, offset: i64) -> Result<u16> {
        let Some(e) = self.entries.get(name) else {
            bail!("no domain named {name:?} in tests/domains.toml: add it there (each test and bench has its own entry)");
        };
        if !(0..e.count).contains(&k) {
            bail!("domain {name:?} has {} id(s); index {k} is out of range", e.count);
        }
        let id = e.base + k + offset;
        if !(0..=MAX_DOMAIN).contains(&id) {
            bail!(
                "domain {name:?}: base {} + index {k} + {OFFSET_VAR} {offset} = {id} is outside the ROS domain ids 0..={MAX_DOMAIN} (ENVIRONMENT.md); pick a smaller offset",
                e.base
            );
        }
        Ok(u16::try_from(id).expect("checked range"))
    }
}

/// `MACFN_DOMAIN_OFFSET` (0 when unset).
pub fn offset() -> Result<i64> {
    match std::env::var(OFFSET_VAR) {
        Err(std::env::VarError::NotPresent) => Ok(0),
        Ok(s) if s.trim().is_empty() => Ok(0),
        Ok(s) => s.trim().parse().with_context(|| format!("{OFFSET_VAR}={s:?} is not an integer")),
        Err(e) => bail!("{OFFSET_VAR}: {e}"),
    }
}

/// The domain of the test or bench `name` (a one-id entry, or the first id of a block).
pub fn domain(name: &str) -> Result<u16> {
    domain_at(name, 0)
}

/// Id `k` of the block `name`.
pub fn domain_at(name: &str, k: i64) -> Result<u16> {
    Table::load()?.id(name, k, offset()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The names a source file asks for: `domain("...")`, `domain_at("...", k)` (Rust and Python).
    fn names_used(text: &str) -> Vec<String> {
        let mut out = Vec::new();
        for pat in ["domain(\"", "domain_at(\""] {
            let mut rest = text;
            while let Some(i) = rest.find(pat) {
                rest = &rest[i + pat.len()..];
                if let Some(j) = rest.find('"') {
                    out.push(rest[..j].to_owned());
                }
            }
        }
        out
    }

    fn sources(dir: &std::path::Path, ext: &str, out: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                sources(&p, ext, out);
            } else if p.extension().is_some_and(|x| x == ext) {
                out.push(p);
            }
        }
    }

    #[test]
    fn the_table_is_valid_and_every_entry_has_exactly_one_user() {
        let t = Table::load().unwrap();
        let mut files = Vec::new();
        sources(&crate::root().join("tests/tests"), "rs", &mut files);
        sources(&crate::root().join("benches"), "py", &mut files);
        let mut users: BTreeMap<String, Vec<String>> = BTreeMap::new();
        for f in &files {
            let text = std::fs::read_to_string(f).unwrap();
            for name in names_used(&text) {
                assert!(t.entries.contains_key(&name), "{} asks for domain {name:?}, which tests/domains.toml lacks", f.display());
            }
            // A user names the entry as a string literal (passed to `domain` directly or not).
            for name in t.entries.keys().filter(|n| text.contains(&format!("\"{n}\""))) {
                users.entry(name.clone()).or_default().push(f.display().to_string());
            }
        }
        for name in t.entries.keys() {
            // pytest reads its entries in sim_bridge/tests/conftest.py; launch files carry their own id;
            // the grid files carry theirs (checked below).
            if name.starts_with("pytest_") || name.starts_with("launch_") || name == "experiment_runs" {
                continue;
            }
            let u = users.get(name).cloned().unwrap_or_default();
            assert_eq!(u.len(), 1, "domain {name:?} must be used by exactly one test or bench file, found {u:?}");
        }
    }

    /// Every grid file's `[domains]` block (experiments/*.toml) lies inside `experiment_runs`.
    #[test]
    fn every_grid_file_takes_its_domains_from_the_experiment_block() {
        let t = Table::load().unwrap();
        let block = t.entries["experiment_runs"];
        let mut files = Vec::new();
        sources(&crate::root().join("experiments"), "toml", &mut files);
        let mut grids = 0;
        for f in files {
            let v: toml::Value = toml::from_str(&std::fs::read_to_string(&f).unwrap()).unwrap();
            let Some(d) = v.get("domains") else { continue };
            let (base, count) = (d["base"].as_integer().unwrap(), d["count"].as_integer().unwrap());
            assert!(
                base >= block.base && base + count <= block.base + block.count,
                "{}: domains {base}..{} lie outside experiment_runs {}..{} of tests/domains.toml",
                f.display(),
                base + count,
                block.base,
                block.base + block.count
            );
            grids += 1;
        }
        assert!(grids >= 3, "small, agents and paper");
    }

    #[test]
    fn overlaps_out_of_range_ids_and_offsets_are_refused() {
        let e = Table::parse("[domains]\na = 3\nb = { base = 2, count = 2 }\n").unwrap_err().to_string();
        assert!(e.contains("domain 3 is listed for both"), "{e}");
        let e = Table::parse("[domains]\na = 102\n").unwrap_err().to_string();
        assert!(e.contains("outside 0..=101"), "{e}");
        let t = Table::parse("[domains]\na = 100\nb = { base = 5, count = 3 }\n").unwrap();
        assert_eq!(t.id("a", 0, 1).unwrap(), 101);
        assert_eq!(t.id("b", 2, 10).unwrap(), 17);
        let e = t.id("a", 0, 2).unwrap_err().to_string();
        assert!(e.contains("MACFN_DOMAIN_OFFSET 2 = 102 is outside"), "{e}");
        assert!(t.id("b", 3, 0).is_err(), "index past the block");
        assert!(t.id("c", 0, 0).unwrap_err().to_string().contains("no domain named \"c\""));
        assert!(t.id("a", 0, -101).is_err(), "negative ids");
    }
}
