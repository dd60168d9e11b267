//! The standard ROS 2 command-line block, `--ros-args ... [--]`, parsed the way rcl parses it
//! (`rcl/src/rcl/arguments.c`, `remap.c`, `rcl_yaml_param_parser`), with no ROS inside:
//!
//! - `-r`/`--remap [node:]from:=to`: topic remaps, and `__ns:=`, `__node:=` (`__name:=`);
//! - `-p`/`--param [node:]name:=value`: the value is YAML (`true`, `3`, `0.5`, `text`, `[1, 2]`);
//! - `--params-file FILE`: `<node pattern>: {ros__parameters: {...}}`, patterns as in rcl
//!   (`/**`, `/**/name`, `/ns/name`, `name`), nested maps flattened with `.`;
//! - `--log-level [logger:=]level` (debug, info, warn, error, fatal);
//! - `--enable-rosout-logs`, `--disable-rosout-logs`, `--enable-stdout-logs`, `--disable-stdout-logs`.
//!
//! Anything else inside the block (`--enclave`, `--log-config-file`, `-x`, ...) is refused with an
//! error naming it: a node that silently ignored a security enclave or a remap would run wrong.
//! Several blocks may be given; each ends at `--` or at the end of the command line. Parameter
//! rules and files apply in the order given (a later one wins), as rcl merges them; remap rules
//! apply first match first.

use std::{collections::BTreeMap, ffi::OsString, path::PathBuf};

use yaml_rust2::{Yaml, YamlLoader};

/// A `--ros-args` block, a parameter value or a params file that cannot be used; the message
/// names the argument, the file or the parameter, and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct RosArgsError(String);

/// Result with a [`RosArgsError`].
pub type Result<T> = std::result::Result<T, RosArgsError>;

macro_rules! bail {
    ($($t:tt)*) => { return Err(RosArgsError(format!($($t)*))) };
}

/// Puts what was being read in front of an error, "context: error", as the messages nest.
trait Context<T> {
    fn with_context<C: std::fmt::Display>(self, context: impl FnOnce() -> C) -> Result<T>;
}

impl<T, E: std::fmt::Display> Context<T> for std::result::Result<T, E> {
    fn with_context<C: std::fmt::Display>(self, context: impl FnOnce() -> C) -> Result<T> {
        self.map_err(|e| RosArgsError(format!("{}: {e}", context())))
    }
}

impl<T> Context<T> for Option<T> {
    fn with_context<C: std::fmt::Display>(self, context: impl FnOnce() -> C) -> Result<T> {
        self.ok_or_else(|| RosArgsError(context().to_string()))
    }
}

/// Starts a ROS argument block.
pub const ROS_ARGS: &str = "--ros-args";

/// A parameter value, with the types of `rcl_interfaces/msg/ParameterValue`.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamValue {
    Bool(bool),
    Integer(i64),
    Double(f64),
    String(String),
    BoolArray(Vec<bool>),
    IntegerArray(Vec<i64>),
    DoubleArray(Vec<f64>),
    StringArray(Vec<String>),
}

impl std::fmt::Display for ParamValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ParamValue::Bool(b) => write!(f, "{b} (bool)"),
            ParamValue::Integer(i) => write!(f, "{i} (integer)"),
            ParamValue::Double(d) => write!(f, "{d} (double)"),
            ParamValue::String(s) => write!(f, "{s:?} (string)"),
            ParamValue::BoolArray(v) => write!(f, "{v:?} (bool array)"),
            ParamValue::IntegerArray(v) => write!(f, "{v:?} (integer array)"),
            ParamValue::DoubleArray(v) => write!(f, "{v:?} (double array)"),
            ParamValue::StringArray(v) => write!(f, "{v:?} (string array)"),
        }
    }
}

/// `[node:]from:=to`, the rule's node (if targeted) and both sides as written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Remap {
    pub node: Option<String>,
    pub from: String,
    pub to: String,
}

/// A parameter rule in command-line order.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamRule {
    /// `-p [node:]name:=value`.
    Value { node: Option<String>, name: String, value: ParamValue },
    /// `--params-file FILE`.
    File(PathBuf),
}

/// A `--log-level` rule: for one logger (a tracing target, or the node's name) or the default.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLevel {
    pub logger: Option<String>,
    /// As tracing spells it: trace, debug, info, warn, error (fatal maps to error).
    pub level: &'static str,
}

/// Everything the `--ros-args` blocks of one command line said.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    /// Topic remaps, in order (not `__ns`/`__node`).
    pub remaps: Vec<Remap>,
    /// `__node:=` rules, in order.
    pub node_name: Vec<Remap>,
    /// `__ns:=` rules, in order.
    pub namespace: Vec<Remap>,
    pub params: Vec<ParamRule>,
    pub log_levels: Vec<LogLevel>,
    /// `--enable-rosout-logs` / `--disable-rosout-logs` (last wins).
    pub rosout: Option<bool>,
    /// `--enable-stdout-logs` / `--disable-stdout-logs` (last wins).
    pub stdout_logs: Option<bool>,
}

impl RosArgs {
    /// No ROS argument at all (no block, or only empty ones).
    pub fn is_empty(&self) -> bool {
        *self == RosArgs::default()
    }
}

/// Arguments rcl knows that this node cannot honour, with why.
const UNSUPPORTED: [(&str, &str); 6] = [
    ("--enclave", "DDS security enclaves are not supported by this node (ros2-client is built without its `security` feature)"),
    ("-e", "DDS security enclaves are not supported by this node (ros2-client is built without its `security` feature)"),
    ("--log-config-file", "log configuration files are not supported; use --log-level or RUST_LOG"),
    ("--log-file-name", "log files are not supported; the node logs to stderr (and /rosout)"),
    ("--enable-external-lib-logs", "external-library logs are not supported"),
    ("--disable-external-lib-logs", "external-library logs are not supported"),
];

/// Splits a command line into the arguments for clap (the program name first) and the
/// parsed `--ros-args` blocks. The arguments before the first block and after each block's
/// `--` go to clap unchanged.
pub fn split(args: impl IntoIterator<Item = OsString>) -> Result<(Vec<OsString>, RosArgs)> {
    let mut rest = Vec::new();
    let mut ros = RosArgs::default();
    let mut it = args.into_iter();
    while let Some(a) = it.next() {
        if a != ROS_ARGS {
            rest.push(a);
            continue;
        }
        // Inside a block until `--` or the end.
        while let Some(a) = it.next() {
            let Some(s) = a.to_str() else { bail!("--ros-args: argument {a:?} is not UTF-8") };
            let mut value = |what: &str| -> Result<String> {
                match it.next() {
                    Some(v) => v.into_string().map_err(|v| RosArgsError(format!("--ros-args {s}: {v:?} is not UTF-8"))),
                    None => bail!("--ros-args {s} needs {what}"),
                }
            };
            match s {
                "--" => break,
                ROS_ARGS => {}
                "-r" | "--remap" => ros.add_remap(&value("a rule from:=to")?)?,
                "-p" | "--param" => {
                    let rule = value("a rule name:=value")?;
                    ros.params.push(parse_param_rule(&rule).with_context(|| format!("--ros-args {s} {rule}"))?);
                }
                "--params-file" => ros.params.push(ParamRule::File(PathBuf::from(value("a YAML file")?))),
                "--log-level" => {
                    let rule = value("a level (debug, info, warn, error, fatal) or logger:=level")?;
                    ros.log_levels.push(parse_log_level(&rule).with_context(|| format!("--ros-args --log-level {rule}"))?);
                }
                "--enable-rosout-logs" => ros.rosout = Some(true),
                "--disable-rosout-logs" => ros.rosout = Some(false),
                "--enable-stdout-logs" => ros.stdout_logs = Some(true),
                "--disable-stdout-logs" => ros.stdout_logs = Some(false),
                other => {
                    if let Some((_, why)) = UNSUPPORTED.iter().find(|(name, _)| *name == other) {
                        bail!("--ros-args {other}: {why}");
                    }
                    bail!(
                        "--ros-args: unknown ROS argument {other:?} (supported: -r/--remap, -p/--param, --params-file, --log-level, \
                         --enable/--disable-rosout-logs, --enable/--disable-stdout-logs; end the block with --)"
                    );
                }
            }
        }
    }
    Ok((rest, ros))
}

/// Splits `[node:]lhs:=rhs`.
fn split_rule(rule: &str) -> Result<(Option<String>, String, String)> {
    let Some((lhs, rhs)) = rule.split_once(":=") else { bail!("not a rule of the form [node:]name:=value") };
    let (node, lhs) = match lhs.split_once(':') {
        Some((node, lhs)) => {
            check_node_name(node).with_context(|| format!("node name {node:?} of the rule"))?;
            (Some(node.to_owned()), lhs)
        }
        None => (None, lhs),
    };
    if lhs.is_empty() {
        bail!("the rule has an empty name before :=");
    }
    Ok((node, lhs.to_owned(), rhs.to_owned()))
}

impl RosArgs {
    fn add_remap(&mut self, rule: &str) -> Result<()> {
        let ctx = || format!("--ros-args -r {rule}");
        let (node, from, to) = split_rule(rule).with_context(ctx)?;
        if to.is_empty() {
            bail!("{}: the rule has nothing after :=", ctx());
        }
        match from.as_str() {
            "__ns" => {
                normalise_namespace(&to).with_context(ctx)?;
                self.namespace.push(Remap { node, from, to });
            }
            "__node" | "__name" => {
                check_node_name(&to).with_context(ctx)?;
                self.node_name.push(Remap { node, from, to });
            }
            f if f.starts_with("__") => bail!("{}: unknown special remap {f} (supported: __ns, __node, __name)", ctx()),
            f if f.contains("://") => bail!("{}: rostopic:// and rosservice:// prefixes are not supported", ctx()),
            _ => {
                check_name(&from).with_context(ctx)?;
                check_name(&to).with_context(ctx)?;
                self.remaps.push(Remap { node, from, to });
            }
        }
        Ok(())
    }
}

/// A ROS node name: letters, digits and `_`, not starting with a digit.
pub fn check_node_name(name: &str) -> Result<()> {
    let ok = name.chars().next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_') && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    if !ok {
        bail!("{name:?} is not a ROS node name (letters, digits and '_', not starting with a digit)");
    }
    Ok(())
}

/// A topic name as a remap rule may write it: absolute, relative or `~`-private, with
/// `{node}`/`{ns}` substitutions.
fn check_name(name: &str) -> Result<()> {
    let body = name.strip_prefix('~').unwrap_or(name);
    let body = body.strip_prefix('/').unwrap_or(body);
    let ok = body.split('/').all(|seg| {
        let seg = seg.replace("{node}", "n").replace("{namespace}", "n").replace("{ns}", "n");
        !seg.is_empty() && seg.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') && !seg.starts_with(|c: char| c.is_ascii_digit())
    });
    if !ok && name != "~" {
        bail!("{name:?} is not a ROS topic name");
    }
    Ok(())
}

/// A namespace as `__ns:=` gives it, made absolute as rcl does (`robot_3` is `/robot_3`);
/// "" for the root namespace.
pub fn normalise_namespace(ns: &str) -> Result<String> {
    let abs = if ns.starts_with('/') { ns.to_owned() } else { format!("/{ns}") };
    crate::contract::parse_namespace(&abs).map_err(|e| RosArgsError(e.to_string()))
}

fn parse_param_rule(rule: &str) -> Result<ParamRule> {
    let (node, name, value) = split_rule(rule)?;
    check_param_name(&name)?;
    let value = parse_value(&value)?;
    Ok(ParamRule::Value { node, name, value })
}

fn check_param_name(name: &str) -> Result<()> {
    // '/' appears in the standard qos_overrides./topic/name.subscription.* names.
    if name.split('.').any(|s| s.is_empty() || !s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/')) {
        bail!("{name:?} is not a parameter name (segments of letters, digits, '_' and '/', joined by '.')");
    }
    Ok(())
}

/// A `-p` value as rcl reads it: one YAML scalar or a flow sequence of one type.
pub fn parse_value(text: &str) -> Result<ParamValue> {
    let docs = YamlLoader::load_from_str(text).map_err(|e| RosArgsError(format!("value {text:?} is not YAML: {e}")))?;
    match docs.as_slice() {
        [] => bail!("empty value (an empty string is '')"),
        [y] => from_yaml(y).with_context(|| format!("value {text:?}")),
        _ => bail!("value {text:?} holds several YAML documents"),
    }
}

/// A YAML node as a parameter value: scalars, or sequences whose items share one type
/// (integers in a sequence with doubles become doubles, as rcl's parser does not: it refuses;
/// so do we).
fn from_yaml(y: &Yaml) -> Result<ParamValue> {
    Ok(match y {
        Yaml::Boolean(b) => ParamValue::Bool(*b),
        Yaml::Integer(i) => ParamValue::Integer(*i),
        Yaml::Real(s) => ParamValue::Double(y.as_f64().with_context(|| format!("{s:?} is not a number"))?),
        Yaml::String(s) => ParamValue::String(s.clone()),
        Yaml::Array(items) => {
            let vals: Vec<ParamValue> = items.iter().map(from_yaml).collect::<Result<_>>()?;
            let same = |f: fn(&ParamValue) -> bool| vals.iter().all(f);
            if vals.is_empty() {
                bail!("an empty sequence has no parameter type");
            } else if same(|v| matches!(v, ParamValue::Bool(_))) {
                ParamValue::BoolArray(vals.iter().filter_map(|v| if let ParamValue::Bool(b) = v { Some(*b) } else { None }).collect())
            } else if same(|v| matches!(v, ParamValue::Integer(_))) {
                ParamValue::IntegerArray(vals.iter().filter_map(|v| if let ParamValue::Integer(b) = v { Some(*b) } else { None }).collect())
            } else if same(|v| matches!(v, ParamValue::Double(_))) {
                ParamValue::DoubleArray(vals.iter().filter_map(|v| if let ParamValue::Double(b) = v { Some(*b) } else { None }).collect())
            } else if same(|v| matches!(v, ParamValue::String(_))) {
                ParamValue::StringArray(vals.iter().filter_map(|v| if let ParamValue::String(b) = v { Some(b.clone()) } else { None }).collect())
            } else {
                bail!("a sequence mixes types (every item must be a bool, an integer, a double or a string)");
            }
        }
        Yaml::Null => bail!("null is not a parameter value"),
        Yaml::Hash(_) => bail!("a map is not a parameter value (in a params file, nested maps are flattened with '.')"),
        Yaml::Alias(_) | Yaml::BadValue => bail!("unsupported YAML (aliases)"),
    })
}

fn parse_log_level(rule: &str) -> Result<LogLevel> {
    let (logger, level) = match rule.split_once(":=") {
        Some((l, v)) if !l.is_empty() => (Some(l.to_owned()), v),
        Some(_) => bail!("empty logger name"),
        None => (None, rule),
    };
    let level = match level.to_ascii_lowercase().as_str() {
        "debug" => "debug",
        "info" => "info",
        "warn" | "warning" => "warn",
        "error" | "fatal" => "error",
        "unset" => "info",
        other => bail!("unknown log level {other:?} (debug, info, warn, error, fatal)"),
    };
    Ok(LogLevel { logger, level })
}

/// A node's name and namespace ("" for the root), after the `__node`/`__ns` rules.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeIdentity {
    pub name: String,
    pub namespace: String,
}

impl NodeIdentity {
    /// `/ns/name`.
    pub fn fully_qualified(&self) -> String {
        format!("{}/{}", self.namespace, self.name)
    }
}

impl RosArgs {
    /// The node's identity: `default_name` in `default_ns`, unless a `__node`/`__ns` rule for
    /// it (untargeted, or targeted at `default_name`) says otherwise; the first matching rule wins.
    pub fn identity(&self, default_name: &str, default_ns: &str) -> Result<NodeIdentity> {
        let first = |rules: &[Remap]| rules.iter().find(|r| r.node.as_deref().is_none_or(|n| n == default_name)).map(|r| r.to.clone());
        let name = first(&self.node_name).unwrap_or_else(|| default_name.to_owned());
        let namespace = match first(&self.namespace) {
            Some(ns) => normalise_namespace(&ns)?,
            None => default_ns.to_owned(),
        };
        Ok(NodeIdentity { name, namespace })
    }

    /// The resolved name of topic `topic` (already fully qualified) for node `id`: the
    /// first remap rule for the node whose expanded `from` equals it gives its expanded `to`.
    pub fn remap_topic(&self, id: &NodeIdentity, topic: &str) -> String {
        for r in &self.remaps {
            if r.node.as_deref().is_some_and(|n| n != id.name) {
                continue;
            }
            if expand(id, &r.from) == topic {
                return expand(id, &r.to);
            }
        }
        topic.to_owned()
    }

    /// The parameter overrides for node `id`, rules and files applied in order (a later one
    /// wins), by name.
    pub fn parameters_for(&self, id: &NodeIdentity) -> Result<BTreeMap<String, ParamValue>> {
        let mut out = BTreeMap::new();
        for rule in &self.params {
            match rule {
                ParamRule::Value { node, name, value } => {
                    if node.as_deref().is_none_or(|n| n == id.name) {
                        out.insert(name.clone(), value.clone());
                    }
                }
                ParamRule::File(path) => {
                    let text = std::fs::read_to_string(path).with_context(|| format!("--params-file {}: cannot read it", path.display()))?;
                    out.extend(params_file(&text, id).with_context(|| format!("--params-file {}", path.display()))?);
                }
            }
        }
        Ok(out)
    }
}

/// A name expanded for node `id` as rcl_expand_topic_name does: `~` is the node's
/// fully qualified name, a relative name goes under the node's namespace, `{node}` and
/// `{ns}` are substituted.
pub fn expand(id: &NodeIdentity, name: &str) -> String {
    let ns_or_root = if id.namespace.is_empty() { "/" } else { id.namespace.as_str() };
    let name = name.replace("{node}", &id.name).replace("{namespace}", ns_or_root).replace("{ns}", ns_or_root);
    if let Some(rest) = name.strip_prefix('~') {
        return format!("{}{rest}", id.fully_qualified());
    }
    if name.starts_with('/') {
        return name;
    }
    format!("{}/{name}", id.namespace)
}

/// Does a params-file key (`/**`, `/**/agent`, `/ns/agent`, `agent`, `/*/agent`) select the
/// node with fully qualified name `fqn`? `*` matches one segment, `**` any number.
fn key_matches(key: &str, fqn: &str) -> bool {
    fn go(pat: &[&str], name: &[&str]) -> bool {
        match pat.split_first() {
            None => name.is_empty(),
            Some((&"**", rest)) => (0..=name.len()).any(|k| go(rest, &name[k..])),
            Some((p, rest)) => name.split_first().is_some_and(|(n, nrest)| (*p == "*" || p == n) && go(rest, nrest)),
        }
    }
    let key = key.trim_start_matches('/');
    let pat: Vec<&str> = key.split('/').collect();
    let name: Vec<&str> = fqn.trim_start_matches('/').split('/').collect();
    go(&pat, &name)
}

/// The parameters a params file gives node `id`, sections applied in file order.
pub fn params_file(text: &str, id: &NodeIdentity) -> Result<BTreeMap<String, ParamValue>> {
    let docs = YamlLoader::load_from_str(text).map_err(|e| RosArgsError(format!("not YAML: {e}")))?;
    let mut out = BTreeMap::new();
    let Some(doc) = docs.first() else { return Ok(out) };
    let Yaml::Hash(nodes) = doc else { bail!("the top level must map node names (e.g. /**) to their ros__parameters") };
    let fqn = id.fully_qualified();
    for (key, section) in nodes {
        let Some(key) = key.as_str() else { bail!("a node key {key:?} is not a string") };
        let Yaml::Hash(section) = section else { bail!("{key}: expected a map with ros__parameters") };
        for (k, params) in section {
            if k.as_str() != Some("ros__parameters") {
                bail!("{key}: unexpected key {k:?} (only ros__parameters)");
            }
            if key_matches(key, &fqn) {
                flatten(params, "", &mut out).with_context(|| format!("{key}.ros__parameters"))?;
            }
        }
    }
    Ok(out)
}

fn flatten(y: &Yaml, prefix: &str, out: &mut BTreeMap<String, ParamValue>) -> Result<()> {
    let Yaml::Hash(map) = y else { bail!("expected a map of parameters") };
    for (k, v) in map {
        let k = match k {
            Yaml::String(s) => s.clone(),
            Yaml::Integer(i) => i.to_string(),
            Yaml::Boolean(b) => b.to_string(),
            other => bail!("parameter name {other:?} is not a string"),
        };
        let name = if prefix.is_empty() { k } else { format!("{prefix}.{k}") };
        if let Yaml::Hash(_) = v {
            flatten(v, &name, out)?;
        } else {
            check_param_name(&name)?;
            out.insert(name.clone(), from_yaml(v).with_context(|| format!("parameter {name}"))?);
        }
    }
    Ok(())
}

/// The log filter of a node when no `--log-level` is given and RUST_LOG is unset.
pub const DEFAULT_LOG: &str = "info,rustdds=off,ros2_client=warn";

/// The tracing targets of this project's crates.
const OUR_TARGETS: [&str; 8] = ["macfn", "macfn_msgs", "macfn_bags", "macfn_flow", "macfn_baselines", "macfn_agent", "macfn_trainer", "macfn_sims"];

impl RosArgs {
    /// The tracing filter the `--log-level` rules ask for (`None` when there are none, or
    /// `"off"` with `--disable-stdout-logs`): a bare level is the default of every logger
    /// (RustDDS stays off, ros2-client at warn unless named); `logger:=level` sets the node's own
    /// crates when the logger is the node's name (or `macfn`), else the tracing target it names
    /// (`rustdds`, `ros2_client`, `macfn::agent`, ...).
    pub fn log_directives(&self, node_name: &str) -> Option<String> {
        if self.stdout_logs == Some(false) {
            return Some("off".into());
        }
        if self.log_levels.is_empty() {
            return None;
        }
        let default = self.log_levels.iter().rev().find(|l| l.logger.is_none()).map_or("info", |l| l.level);
        let mut d = vec![default.to_owned(), "rustdds=off".to_owned(), "ros2_client=warn".to_owned()];
        for l in self.log_levels.iter().filter(|l| l.logger.is_some()) {
            let logger = l.logger.as_deref().unwrap_or_default();
            if logger == node_name || logger == "macfn" {
                d.extend(OUR_TARGETS.iter().map(|t| format!("{t}={}", l.level)));
            } else {
                d.push(format!("{logger}={}", l.level));
            }
        }
        Some(d.join(","))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(s: &str) -> Vec<OsString> {
        s.split_whitespace().map(OsString::from).collect()
    }

    fn id(name: &str, ns: &str) -> NodeIdentity {
        NodeIdentity { name: name.into(), namespace: ns.into() }
    }

    #[test]
    fn a_launch_ros_command_line_splits_into_clap_args_and_the_ros_block() {
        let (rest, ros) = split(args("macfn agent --id 0 --ros-args -r __node:=x -r __ns:=/y --params-file /tmp/p.yaml")).unwrap();
        assert_eq!(rest, args("macfn agent --id 0"));
        assert_eq!(ros.node_name, [Remap { node: None, from: "__node".into(), to: "x".into() }]);
        assert_eq!(ros.namespace[0].to, "/y");
        assert_eq!(ros.params, [ParamRule::File("/tmp/p.yaml".into())]);
        assert_eq!(ros.identity("macfn_agent_0", "").unwrap(), id("x", "/y"));
        // `--` ends a block, the rest goes back to clap; a second block adds to the first.
        let (rest, ros) = split(args("macfn --ros-args -p k:=5 -- agent --id 1 --ros-args --log-level debug")).unwrap();
        assert_eq!(rest, args("macfn agent --id 1"));
        assert_eq!(ros.params, [ParamRule::Value { node: None, name: "k".into(), value: ParamValue::Integer(5) }]);
        assert_eq!(ros.log_levels, [LogLevel { logger: None, level: "debug" }]);
        let (rest, ros) = split(args("macfn agent --id 0")).unwrap();
        assert!(ros.is_empty() && rest.len() == 4);
        assert!(split(args("macfn --ros-args")).unwrap().1.is_empty());
    }

    #[test]
    fn unknown_and_unsupported_ros_arguments_are_refused_by_name() {
        for (line, needle) in [
            ("a --ros-args -x", "\"-x\""),
            ("a --ros-args --enclave /e", "--enclave"),
            ("a --ros-args -e /e", "-e"),
            ("a --ros-args --log-config-file f", "--log-config-file"),
            ("a --ros-args -r", "needs a rule"),
            ("a --ros-args -r nothing", "not a rule"),
            ("a --ros-args -r __bogus:=1", "__bogus"),
            ("a --ros-args -r __ns:=/9x", "9x"),
            ("a --ros-args -r __node:=a-b", "a-b"),
            ("a --ros-args -r a:=b-c", "b-c"),
            ("a --ros-args -p k:=", "empty value"),
            ("a --ros-args -p k:=[1,x]", "mixes"),
            ("a --ros-args -p bad-name:=1", "bad-name"),
            ("a --ros-args --log-level loud", "loud"),
        ] {
            let e = format!("{:#}", split(args(line)).unwrap_err());
            assert!(e.contains(needle), "{line}: {e}");
        }
        // A value with a space (one argv entry) parses.
        let (_, ros) = split(vec!["a".into(), "--ros-args".into(), "-p".into(), "v:=[1, 2]".into()]).unwrap();
        assert_eq!(ros.params, [ParamRule::Value { node: None, name: "v".into(), value: ParamValue::IntegerArray(vec![1, 2]) }]);
    }

    #[test]
    fn log_levels_become_tracing_directives() {
        let (_, ros) = split(args("a --ros-args --log-level warn --log-level agent:=debug --log-level rustdds:=info")).unwrap();
        let d = ros.log_directives("agent").unwrap();
        assert!(d.starts_with("warn,rustdds=off,ros2_client=warn,macfn=debug,"), "{d}");
        assert!(d.ends_with("macfn_agent=debug,macfn_trainer=debug,macfn_sims=debug,rustdds=info"), "{d}");
        assert_eq!(RosArgs::default().log_directives("agent"), None);
        let (_, ros) = split(args("a --ros-args --log-level FATAL --disable-stdout-logs")).unwrap();
        assert_eq!(ros.log_directives("agent").as_deref(), Some("off"));
        let (_, ros) = split(args("a --ros-args --log-level Fatal")).unwrap();
        assert_eq!(ros.log_directives("x").as_deref(), Some("error,rustdds=off,ros2_client=warn"));
    }

    #[test]
    fn values_are_typed_as_yaml() {
        let v = |s| parse_value(s).unwrap();
        assert_eq!(v("true"), ParamValue::Bool(true));
        assert_eq!(v("False"), ParamValue::Bool(false));
        assert_eq!(v("42"), ParamValue::Integer(42));
        assert_eq!(v("-3"), ParamValue::Integer(-3));
        assert_eq!(v("0.5"), ParamValue::Double(0.5));
        assert_eq!(v("1e3"), ParamValue::Double(1000.0));
        assert_eq!(v("best_effort"), ParamValue::String("best_effort".into()));
        assert_eq!(v("'42'"), ParamValue::String("42".into()));
        assert_eq!(v("/tmp/w.safetensors"), ParamValue::String("/tmp/w.safetensors".into()));
        assert_eq!(v("[0.5, 1.5]"), ParamValue::DoubleArray(vec![0.5, 1.5]));
        assert_eq!(v("[a, b]"), ParamValue::StringArray(vec!["a".into(), "b".into()]));
        assert!(parse_value("{a: 1}").is_err());
        assert!(parse_value("~").is_err());
    }

    #[test]
    fn node_targeted_rules_apply_to_their_node_only() {
        let (_, ros) = split(args("a --ros-args -r other:__node:=o -r macfn_agent_0:__ns:=/r0 -p other:k:=1 -p macfn_agent_0:k:=2 -r other:/a:=/b")).unwrap();
        let me = ros.identity("macfn_agent_0", "/run").unwrap();
        assert_eq!(me, id("macfn_agent_0", "/r0"));
        assert_eq!(ros.parameters_for(&me).unwrap()["k"], ParamValue::Integer(2));
        assert_eq!(ros.remap_topic(&me, "/a"), "/a");
        assert_eq!(ros.remap_topic(&id("other", ""), "/a"), "/b");
        // No rule: the defaults (the run's namespace).
        assert_eq!(RosArgs::default().identity("n", "/run").unwrap(), id("n", "/run"));
        // A relative namespace is made absolute, as rcl does.
        let (_, ros) = split(args("a --ros-args -r __ns:=robot_3")).unwrap();
        assert_eq!(ros.identity("n", "").unwrap().namespace, "/robot_3");
    }

    #[test]
    fn remaps_expand_relative_private_and_absolute_names() {
        let me = id("agent", "/robot_3");
        assert_eq!(expand(&me, "obs"), "/robot_3/obs");
        assert_eq!(expand(&me, "~/diag"), "/robot_3/agent/diag");
        assert_eq!(expand(&me, "/abs"), "/abs");
        assert_eq!(expand(&me, "{node}/x"), "/robot_3/agent/x");
        assert_eq!(expand(&id("agent", ""), "obs"), "/obs");
        let (_, ros) = split(args("a --ros-args -r agent_0/observation:=/camera/obs -r /macfn/task:=task2 -r /x:=/y -r /x:=/z")).unwrap();
        assert_eq!(ros.remap_topic(&me, "/robot_3/agent_0/observation"), "/camera/obs");
        assert_eq!(ros.remap_topic(&me, "/macfn/task"), "/robot_3/task2");
        assert_eq!(ros.remap_topic(&me, "/x"), "/y", "the first matching rule wins");
        assert_eq!(ros.remap_topic(&me, "/robot_3/agent_0/action"), "/robot_3/agent_0/action");
    }

    #[test]
    fn params_files_follow_the_ros_parameters_layout_and_wildcards() {
        let text = "
/**:
  ros__parameters:
    k: 10
    use_sim_time: true
/robots/agent:
  ros__parameters:
    k: 20
    qos_overrides:
      /agent_0/observation:
        subscription:
          reliability: best_effort
other:
  ros__parameters:
    k: 30
/**/agent:
  ros__parameters:
    greedy: true
";
        let p = params_file(text, &id("agent", "/robots")).unwrap();
        assert_eq!(p["k"], ParamValue::Integer(20), "later sections win");
        assert_eq!(p["use_sim_time"], ParamValue::Bool(true));
        assert_eq!(p["greedy"], ParamValue::Bool(true));
        assert_eq!(p["qos_overrides./agent_0/observation.subscription.reliability"], ParamValue::String("best_effort".into()));
        let q = params_file(text, &id("other", "")).unwrap();
        assert_eq!(q["k"], ParamValue::Integer(30));
        assert!(!q.contains_key("greedy"));
        assert!(key_matches("/*/agent", "/robots/agent") && !key_matches("/*/agent", "/agent") && key_matches("/**", "/a/b/c"));
        for bad in ["- 1", "/**: 3", "/**:\n  params: {}", "/**:\n  ros__parameters:\n    k: [1, a]"] {
            assert!(params_file(bad, &id("agent", "")).is_err(), "{bad}");
        }
    }

    #[test]
    fn parameter_rules_and_files_apply_in_command_line_order() {
        let dir = std::env::temp_dir().join(format!("macfn-rosargs-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("p.yaml");
        std::fs::write(&f, "/**:\n  ros__parameters:\n    k: 7\n    seed: 3\n").unwrap();
        let line = format!("a --ros-args -p k:=1 --params-file {} -p seed:=9", f.display());
        let (_, ros) = split(args(&line)).unwrap();
        let p = ros.parameters_for(&id("n", "")).unwrap();
        assert_eq!((&p["k"], &p["seed"]), (&ParamValue::Integer(7), &ParamValue::Integer(9)));
        let (_, ros) = split(args("a --ros-args --params-file /nonexistent/p.yaml")).unwrap();
        assert!(format!("{:#}", ros.parameters_for(&id("n", "")).unwrap_err()).contains("/nonexistent/p.yaml"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
