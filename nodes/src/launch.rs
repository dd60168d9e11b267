//! `macfn launch <file>`: starts the processes of a run from one TOML file,
//! all in one ROS domain, prefixes their output with their names, and stops
//! every child (SIGINT, then SIGKILL after a grace period) on Ctrl-C, when one
//! of them fails (naming it and its exit status), or when the `main` process
//! finishes. `--only <role>` starts just one machine's part of the same file.
//! The file's format, its checks and the `{KEY}` substitution are `macfn-launchfile`'s.

use std::{
    collections::BTreeMap,
    io::{BufRead, BufReader, Write},
    path::{Path, PathBuf},
    process::{Child, Command, ExitStatus, Stdio},
    sync::{
        atomic::{AtomicBool, Ordering},
        Arc,
    },
    time::{Duration, Instant},
};

use anyhow::{bail, Context as _, Result};
use macfn_launchfile::{substitute, LaunchFile};
use macfn_msgs::contract::{self, AGENT_NAMESPACE_ENV, NAMESPACE_ENV};
use nix::{sys::signal, unistd::Pid};

/// Options of `macfn launch`.
#[derive(Debug, Clone, clap::Args)]
pub struct LaunchArgs {
    /// The launch file (TOML; see `launch/*.toml`).
    pub file: PathBuf,
    /// Start only the processes of these roles (e.g. `--only agents` on an agent host).
    #[arg(long)]
    pub only: Vec<String>,
    /// ROS domain for every child. Precedence: this flag, then the caller's ROS_DOMAIN_ID,
    /// then the file's `[run] domain_id`, then 0.
    #[arg(long)]
    pub domain_id: Option<u16>,
    /// Run directory (overrides the file's `run.run_dir`).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Extra `KEY=VALUE` substitutions for `{KEY}` placeholders in commands.
    #[arg(long = "set", value_parser = parse_kv)]
    pub set: Vec<(String, String)>,
}

fn parse_kv(s: &str) -> Result<(String, String), String> {
    s.split_once('=').map(|(k, v)| (k.to_owned(), v.to_owned())).ok_or_else(|| format!("expected KEY=VALUE, got {s:?}"))
}

pub(crate) struct Running {
    pub name: String,
    pub main: bool,
    pub child: Child,
    pub status: Option<ExitStatus>,
}

/// Starts one child in `domain` in its own process group (a terminal Ctrl-C
/// reaches only us, and we stop the children once, in order), its output
/// prefixed with `name` unless `terminal`.
pub(crate) fn spawn_child(name: &str, argv: &[String], domain: u16, namespace: &str, env: &BTreeMap<String, String>, terminal: bool) -> Result<Child> {
    let mut cmd = Command::new(&argv[0]);
    cmd.args(&argv[1..]).env("ROS_DOMAIN_ID", domain.to_string()).env(NAMESPACE_ENV, namespace).envs(env);
    if std::env::var_os("ROS_DISTRO").is_none() {
        // What a sourced ROS 2 Jazzy setup would set; ros2-client warns without it.
        cmd.env("ROS_DISTRO", "jazzy");
    }
    std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
    if !terminal {
        cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
    }
    let mut child = cmd.spawn().with_context(|| format!("cannot start {name} ({})", argv.join(" ")))?;
    if let Some(out) = child.stdout.take() {
        pipe_lines(name.to_owned(), out, false);
    }
    if let Some(err) = child.stderr.take() {
        pipe_lines(name.to_owned(), err, true);
    }
    eprintln!("[launch] started {name} (pid {}): {}", child.id(), argv.join(" "));
    Ok(child)
}

/// Threads copying children's output; [`drain_output`] lets them finish.
static READERS: std::sync::Mutex<Vec<std::thread::JoinHandle<()>>> = std::sync::Mutex::new(Vec::new());

/// Waits (at most `limit`) until every output-copying thread has reached the end of
/// its pipe, so the last lines of stopped children are printed before we exit.
pub(crate) fn drain_output(limit: Duration) {
    let deadline = Instant::now() + limit;
    let Ok(mut readers) = READERS.lock() else { return };
    while Instant::now() < deadline && readers.iter().any(|h| !h.is_finished()) {
        std::thread::sleep(Duration::from_millis(10));
    }
    readers.retain(|h| !h.is_finished());
}

fn pipe_lines(name: String, reader: impl std::io::Read + Send + 'static, to_stderr: bool) {
    let handle = std::thread::spawn(move || {
        for line in BufReader::new(reader).lines() {
            let Ok(line) = line else { break };
            if to_stderr {
                let _ = writeln!(std::io::stderr().lock(), "[{name}] {line}");
            } else {
                let _ = writeln!(std::io::stdout().lock(), "[{name}] {line}");
            }
        }
    });
    if let Ok(mut r) = READERS.lock() {
        r.push(handle);
    }
}

pub(crate) fn stop_all(procs: &mut [Running], grace: Duration) {
    for p in procs.iter_mut().filter(|p| p.status.is_none()) {
        let _ = signal::kill(Pid::from_raw(p.child.id() as i32), signal::Signal::SIGINT);
    }
    let deadline = Instant::now() + grace;
    while Instant::now() < deadline && procs.iter().any(|p| p.status.is_none()) {
        for p in procs.iter_mut().filter(|p| p.status.is_none()) {
            if let Ok(Some(s)) = p.child.try_wait() {
                p.status = Some(s);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    for p in procs.iter_mut().filter(|p| p.status.is_none()) {
        eprintln!("[launch] {} did not stop within {:.1} s of SIGINT: killing it", p.name, grace.as_secs_f64());
        // A child that ignores SIGINT is hung: its threads' stacks say where, before they go.
        match thread_stacks(p.child.id()) {
            Some(text) => {
                for line in text.lines() {
                    eprintln!("[launch] {} stacks: {line}", p.name);
                }
            }
            None => eprintln!("[launch] {}: no stacks (gdb not on PATH or it failed)", p.name),
        }
        let _ = p.child.kill();
        p.status = p.child.wait().ok();
    }
}

/// The backtraces of every thread of process `pid`, from `gdb -batch` (at most 60 s), or None
/// without gdb. For the diagnosis of a hung child only: nothing depends on it.
pub(crate) fn thread_stacks(pid: u32) -> Option<String> {
    let out = Command::new("timeout")
        .args(["60", "gdb", "-nx", "-batch", "-p", &pid.to_string(), "-ex", "thread apply all bt"])
        .stdin(Stdio::null())
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stdout);
    let stacks: String = text.lines().filter(|l| l.starts_with("Thread ") || l.starts_with('#')).map(|l| format!("{l}\n")).collect();
    (!stacks.is_empty()).then_some(stacks)
}

/// The run's ROS domain: `--domain-id`, else the caller's ROS_DOMAIN_ID, else the file's, else 0.
fn pick_domain(flag: Option<u16>, env: Option<u16>, file: Option<u16>) -> u16 {
    flag.or(env).or(file).unwrap_or(0)
}

/// Runs a launch file; returns the exit code for the launcher.
/// `namespace`: the caller's (`--namespace` or MACFN_NAMESPACE, checked), which wins over
/// the file's `[run] namespace`; `agents` likewise the agents' namespace pattern
/// (`--agent-namespace` or MACFN_AGENT_NAMESPACE) over `[run] agent_namespace`.
pub fn run(args: LaunchArgs, namespace: Option<&str>, agents: Option<&str>) -> Result<i32> {
    let file = LaunchFile::load(&args.file)?;
    let roles: Vec<&str> = file.processes.iter().map(|p| p.role.as_str()).collect();
    for r in &args.only {
        if !roles.contains(&r.as_str()) {
            bail!("--only {r}: no process has that role in {} (roles: {})", args.file.display(), roles.join(", "));
        }
    }
    let domain = pick_domain(args.domain_id, crate::ros::domain_id_in_env()?, file.run.domain_id);
    if !(file.run.stop_grace_s.is_finite() && file.run.stop_grace_s >= 0.0) {
        bail!("{}: run.stop_grace_s = {} must be a finite number of seconds >= 0", args.file.display(), file.run.stop_grace_s);
    }
    let namespace = match (namespace, &file.run.namespace) {
        (Some(ns), _) => ns.to_owned(),
        (None, Some(ns)) => contract::parse_namespace(ns).with_context(|| format!("{}: run.namespace", args.file.display()))?,
        (None, None) => String::new(),
    };
    if let Some(p) = file.processes.iter().find(|p| p.respawn && !(p.respawn_delay_s.is_finite() && p.respawn_delay_s >= 0.0)) {
        bail!("{}: process {}: respawn_delay_s = {} must be a finite number of seconds >= 0", args.file.display(), p.name, p.respawn_delay_s);
    }
    let namespace = namespace.as_str();
    let agents = match (agents, &file.run.agent_namespace) {
        (Some(p), _) => p.to_owned(),
        (None, Some(p)) => contract::parse_agent_namespace(p).with_context(|| format!("{}: run.agent_namespace", args.file.display()))?,
        (None, None) => String::new(),
    };
    let time = chrono_like_now();
    let mut vars = file.vars(&time, args.set.iter().map(|(k, v)| (k, v)));
    let run_dir = match &args.run_dir {
        Some(d) => d.display().to_string(),
        None => substitute(file.run.run_dir.as_deref().unwrap_or("runs/{name}__{time}"), &vars)?,
    };
    std::fs::create_dir_all(&run_dir).with_context(|| format!("cannot create run directory {run_dir}"))?;
    std::fs::copy(&args.file, Path::new(&run_dir).join("launch.toml")).ok();
    vars.insert("run_dir".into(), run_dir.clone());
    vars.insert("macfn".into(), std::env::current_exe().context("cannot locate the macfn binary")?.display().to_string());
    vars.insert("python".into(), std::env::var("MACFN_PYTHON").unwrap_or_else(|_| "python3".into()));

    let interrupted = Arc::new(AtomicBool::new(false));
    let flag = interrupted.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)).context("cannot install the Ctrl-C handler")?;

    eprintln!(
        "[launch] run directory {run_dir}, ROS_DOMAIN_ID={domain}, namespace {}{}",
        if namespace.is_empty() { "/" } else { namespace },
        if agents.is_empty() { String::new() } else { format!(", agents under {agents}") }
    );
    let grace = Duration::from_secs_f64(file.run.stop_grace_s.max(0.1));
    let mut procs: Vec<Running> = Vec::new();
    // Per process: how to start it again, when it respawns.
    let mut respawns: Vec<Option<Respawn>> = Vec::new();
    for spec in file.processes.iter().filter(|p| args.only.is_empty() || args.only.contains(&p.role)) {
        for i in 0..spec.count.resolve(&vars, &spec.name)? {
            let (name, argv) = spec.instance(&vars, i)?;
            let mut env = spec.env.clone();
            env.insert(AGENT_NAMESPACE_ENV.to_owned(), agents.clone());
            let child = match spawn_child(&name, &argv, domain, namespace, &env, spec.terminal) {
                Ok(c) => c,
                Err(e) => {
                    stop_all(&mut procs, grace);
                    return Err(e);
                }
            };
            respawns.push(spec.respawn.then(|| Respawn {
                argv,
                env,
                terminal: spec.terminal,
                delay: Duration::from_secs_f64(spec.respawn_delay_s),
                max: spec.respawn_max,
                done: 0,
                at: None,
            }));
            procs.push(Running { name, main: spec.main, child, status: None });
        }
    }

    loop {
        if interrupted.load(Ordering::SeqCst) {
            eprintln!("[launch] interrupted: stopping {} processes", procs.iter().filter(|p| p.status.is_none()).count());
            stop_all(&mut procs, grace);
            drain_output(Duration::from_secs(2));
            return Ok(130);
        }
        for idx in 0..procs.len() {
            // A respawn that is due: the same command, environment and output again.
            if let Some(r) = respawns[idx].as_mut().filter(|r| r.at.is_some_and(|t| Instant::now() >= t)) {
                r.at = None;
                r.done += 1;
                let name = procs[idx].name.clone();
                match spawn_child(&name, &r.argv, domain, namespace, &r.env, r.terminal) {
                    Ok(child) => {
                        eprintln!("[launch] {name} respawned (pid {}; respawn {} of {})", child.id(), r.done, r.max);
                        procs[idx].child = child;
                        procs[idx].status = None;
                    }
                    Err(e) => {
                        stop_all(&mut procs, grace);
                        return Err(e.context(format!("respawning {name}")));
                    }
                }
            }
            if procs[idx].status.is_some() {
                continue;
            }
            if let Some(status) = procs[idx].child.try_wait().context("waiting for a child")? {
                procs[idx].status = Some(status);
                let name = procs[idx].name.clone();
                if let Some(r) = respawns[idx].as_mut().filter(|r| !status.success() && r.done < r.max) {
                    eprintln!("[launch] {name} failed ({status}); respawning it in {:.1} s ({} of {})", r.delay.as_secs_f64(), r.done + 1, r.max);
                    r.at = Some(Instant::now() + r.delay);
                    continue;
                }
                if !status.success() {
                    eprintln!("[launch] {name} failed ({status}); stopping the others");
                    stop_all(&mut procs, grace);
                    eprintln!("[launch] run failed: {name} exited with {status}");
                    drain_output(Duration::from_secs(2));
                    return Ok(1);
                }
                eprintln!("[launch] {name} finished");
                if procs[idx].main {
                    stop_all(&mut procs, grace);
                    let failed: Vec<String> = procs
                        .iter()
                        .filter(|p| !p.status.is_some_and(|s| s.success() || s.code().is_none() || s.code() == Some(130)))
                        .map(|p| format!("{} ({})", p.name, p.status.map_or("unknown".into(), |s| s.to_string())))
                        .collect();
                    if !failed.is_empty() {
                        eprintln!("[launch] stopped after {name} finished; these did not exit cleanly: {}", failed.join(", "));
                    }
                    drain_output(Duration::from_secs(2));
                    return Ok(0);
                }
            }
        }
        if procs.iter().all(|p| p.status.is_some()) && respawns.iter().flatten().all(|r| r.at.is_none()) {
            drain_output(Duration::from_secs(2));
            return Ok(0);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// How to start a process again (`respawn = true` in its launch-file entry).
struct Respawn {
    argv: Vec<String>,
    env: BTreeMap<String, String>,
    terminal: bool,
    delay: Duration,
    max: u32,
    /// Respawns so far.
    done: u32,
    /// When the next start is due (after a failure).
    at: Option<Instant>,
}

/// `YYYYmmdd-HHMMSS` in UTC, for run directory names.
fn chrono_like_now() -> String {
    chrono::Utc::now().format("%Y%m%d-%H%M%S").to_string()
}

#[cfg(test)]
mod tests {
    use super::pick_domain;

    /// A child that ignores SIGINT is killed after the grace period; where gdb is installed
    /// (these machines and CI), its stacks are taken first.
    #[test]
    fn a_child_that_ignores_sigint_is_killed_and_its_stacks_taken() {
        let child = std::process::Command::new("sh").args(["-c", "trap '' INT; exec sleep 30"]).spawn().unwrap();
        let pid = child.id();
        std::thread::sleep(std::time::Duration::from_millis(200));
        if std::process::Command::new("gdb").arg("--version").output().is_ok_and(|o| o.status.success()) {
            let stacks = super::thread_stacks(pid).expect("gdb is installed, so the stacks of a live process come back");
            assert!(stacks.contains("Thread 1") && stacks.contains("#0"), "{stacks}");
        } else {
            eprintln!("gdb not on PATH: the stacks part of this test does not run");
        }
        let mut procs = vec![super::Running { name: "stubborn".into(), main: false, child, status: None }];
        let t = std::time::Instant::now();
        super::stop_all(&mut procs, std::time::Duration::from_millis(300));
        assert!(procs[0].status.is_some(), "stop_all returned with the child still running");
        assert!(t.elapsed() < std::time::Duration::from_secs(25), "the kill waited for the child's own exit");
        assert!(!std::path::Path::new(&format!("/proc/{pid}")).exists(), "pid {pid} is still there");
    }

    #[test]
    fn the_flag_wins_then_the_callers_domain_then_the_files() {
        assert_eq!(pick_domain(Some(7), Some(9), Some(42)), 7);
        assert_eq!(pick_domain(None, Some(9), Some(42)), 9, "a user's ROS_DOMAIN_ID beats the launch file's default");
        assert_eq!(pick_domain(None, None, Some(42)), 42);
        assert_eq!(pick_domain(None, None, None), 0);
    }
}
