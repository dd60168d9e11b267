//! The paper's published numbers (`experiments/paper_numbers.toml`), shown next to ours.

use std::{collections::BTreeMap, path::Path};

use serde::Deserialize;

use crate::{io_err, Error, Result};

/// The file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperNumbers {
    /// Where the numbers come from.
    pub source: String,
    /// How comparable they are with ours (one sentence, printed under each paper table).
    pub comparability: String,
    #[serde(rename = "table")]
    pub tables: Vec<PaperTable>,
}

/// One of the paper's tables: mean and std per method, one entry per agent count.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperTable {
    /// "Table 1".
    pub label: String,
    pub task: String,
    /// "greedy_return" (the paper's average test return).
    pub metric: String,
    /// Seeds (trials) the paper averaged over.
    pub seeds: usize,
    pub agents: Vec<usize>,
    /// method -> [[mean, std] per agent count].
    pub values: BTreeMap<String, Vec<[f64; 2]>>,
}

impl PaperNumbers {
    /// Reads and checks the file: known methods and metrics, one value per agent count.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(io_err(path))?;
        let bad = |detail: String| Error::Parse { path: path.display().to_string(), detail };
        let p: PaperNumbers = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
        for t in &p.tables {
            if t.metric != "greedy_return" {
                return Err(bad(format!("{}: metric {:?} (only greedy_return is published)", t.label, t.metric)));
            }
            for (m, v) in &t.values {
                if macfn_trainer::methods::method(m).is_none() {
                    return Err(bad(format!("{}: unknown method {m:?}", t.label)));
                }
                if v.len() != t.agents.len() {
                    return Err(bad(format!("{}: {m} has {} values for {} agent counts", t.label, v.len(), t.agents.len())));
                }
            }
        }
        Ok(p)
    }

    /// The tables of `task` and `metric`.
    pub fn for_task<'a>(&'a self, task: &'a str, metric: &'a str) -> impl Iterator<Item = &'a PaperTable> + 'a {
        self.tables.iter().filter(move |t| t.task == task && t.metric == metric)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_repository_file_holds_tables_1_and_2() {
        let p = PaperNumbers::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/paper_numbers.toml")).unwrap();
        let t1 = p.for_task("food-collection-sparse", "greedy_return").next().unwrap();
        assert_eq!((t1.label.as_str(), t1.agents.as_slice(), t1.seeds), ("Table 1", &[3, 4, 5][..], 5));
        // MACFN N = 5 of Table 1: 2.35 +- 0.13; FACMAC N = 3 of Table 2: 1.09 +- 0.05.
        assert_eq!(t1.values["macfn"][2], [2.35, 0.13]);
        let t2 = p.for_task("predator-prey-sparse", "greedy_return").next().unwrap();
        assert_eq!(t2.values["facmac"][0], [1.09, 0.05]);
        assert_eq!(t2.values.len(), 6, "every method");
    }
}
