//! The policy file every agent node loads, whatever method trained it: safetensors
//! ([`crate::tensors`]) whose `__metadata__` holds "format" = [`FORMAT`], "format_version" =
//! [`FORMAT_VERSION`], "kind" (which decision rule the tensors feed: [`KIND_FLOW`] for MACFN's
//! flow network; the baselines name theirs) and the [`PolicyHeader`] fields, each JSON-encoded.
//! A kind's own fields and tensors come on top; a file without "kind" is a flow file.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use crate::error::{check_len, Error, Result};
use crate::sample::check_box;
use crate::tensors::{check_format, json, meta_field};

/// The "format" metadata value of a policy file.
pub const FORMAT: &str = "macfn-policy";
/// The policy-file format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// The "kind" of a flow policy file (MACFN).
pub const KIND_FLOW: &str = "flow";

/// What every policy file says about the policy besides its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyHeader {
    /// Task name.
    pub task: String,
    /// Agent index.
    pub agent: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Lower corner of the action box.
    pub action_low: Vec<f32>,
    /// Upper corner of the action box.
    pub action_high: Vec<f32>,
    /// Hidden widths of the network.
    pub hidden: Vec<usize>,
    /// Training version (monotone; the number of updates behind it).
    pub version: u64,
}

impl PolicyHeader {
    /// Checks that the fields can describe a policy: a finite box of `act_dim` bounds each,
    /// no zero width.
    pub fn validate(&self) -> Result<()> {
        if self.action_low.len() != self.act_dim || self.action_high.len() != self.act_dim {
            return Err(Error::Meta {
                field: "action_low/action_high".into(),
                value: format!("{:?} / {:?}", self.action_low, self.action_high),
                reason: format!("need act_dim = {} bounds each", self.act_dim),
            });
        }
        check_box(&self.action_low, &self.action_high)?;
        if self.obs_dim + self.act_dim == 0 || self.act_dim == 0 || self.hidden.contains(&0) {
            return Err(Error::Meta {
                field: "obs_dim/act_dim/hidden".into(),
                value: format!("{} / {} / {:?}", self.obs_dim, self.act_dim, self.hidden),
                reason: "zero width".into(),
            });
        }
        Ok(())
    }

    /// The metadata map of a file of `kind` with this header.
    pub fn to_meta(&self, kind: &str) -> HashMap<String, String> {
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert("format_version".to_string(), FORMAT_VERSION.to_string());
        meta.insert("kind".to_string(), kind.to_string());
        meta.insert("task".to_string(), json(&self.task));
        meta.insert("agent".to_string(), json(&self.agent));
        meta.insert("obs_dim".to_string(), json(&self.obs_dim));
        meta.insert("act_dim".to_string(), json(&self.act_dim));
        meta.insert("action_low".to_string(), json(&self.action_low));
        meta.insert("action_high".to_string(), json(&self.action_high));
        meta.insert("hidden".to_string(), json(&self.hidden));
        meta.insert("version".to_string(), json(&self.version));
        meta
    }

    /// The header of a policy file's metadata (format and version checked, fields validated).
    pub fn from_meta(meta: &HashMap<String, String>) -> Result<Self> {
        check_format(meta, FORMAT, FORMAT_VERSION)?;
        let h = PolicyHeader {
            task: meta_field(meta, "task")?,
            agent: meta_field(meta, "agent")?,
            obs_dim: meta_field(meta, "obs_dim")?,
            act_dim: meta_field(meta, "act_dim")?,
            action_low: meta_field(meta, "action_low")?,
            action_high: meta_field(meta, "action_high")?,
            hidden: meta_field(meta, "hidden")?,
            version: meta_field(meta, "version")?,
        };
        h.validate()?;
        Ok(h)
    }

    /// Error naming the first field where this policy and the node (`task`, `agent`, its
    /// dimensions) disagree.
    pub fn check_matches(&self, task: &str, agent: usize, obs_dim: usize, act_dim: usize) -> Result<()> {
        let mismatch = |field, policy: String, node: String| Err(Error::PolicyMismatch { field, policy, node });
        if self.task != task {
            return mismatch("task", format!("{:?}", self.task), format!("{task:?}"));
        }
        if self.agent != agent {
            return mismatch("agent", self.agent.to_string(), agent.to_string());
        }
        if self.obs_dim != obs_dim {
            return mismatch("obs_dim", self.obs_dim.to_string(), obs_dim.to_string());
        }
        if self.act_dim != act_dim {
            return mismatch("act_dim", self.act_dim.to_string(), act_dim.to_string());
        }
        Ok(())
    }

    /// Error unless `obs` is a finite observation of `obs_dim` values.
    pub fn check_observation(&self, obs: &[f32]) -> Result<()> {
        check_len("observation (obs_dim)", self.obs_dim, obs.len())?;
        crate::error::check_finite("observation", obs)
    }
}

/// The "kind" of a policy file's metadata ([`KIND_FLOW`] when it names none).
pub fn kind_of(meta: &HashMap<String, String>) -> &str {
    meta.get("kind").map_or(KIND_FLOW, String::as_str)
}
