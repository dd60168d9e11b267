//! The processes of one test: started with a domain and a log file each, waited for by sync
//! points (a log line, an exit, any condition), stopped by signal, and killed and reaped when
//! the test ends, pass or fail (the directory stays for inspection when it fails).

use std::{
    ffi::OsStr,
    io::Write,
    path::{Path, PathBuf},
    process::{Child, ChildStdin, Command, ExitStatus, Stdio},
    time::{Duration, Instant},
};

use anyhow::{bail, Context, Result};

use crate::player::{Report, Scenario};

/// One child process.
struct Proc {
    name: String,
    child: Child,
    log: PathBuf,
    /// Stopped with SIGINT (then SIGKILL after a grace period) rather than SIGKILL: a
    /// `macfn launch` stops its children only when it is signalled.
    gentle: bool,
}

/// The processes and the directory of one test.
pub struct Run {
    dir: PathBuf,
    procs: Vec<Proc>,
    /// The directory belongs to the caller: not removed on drop.
    keep_dir: bool,
}

/// Polls `cond` every 10 ms until it holds or `timeout` passes: the one way tests wait.
pub fn wait_until(what: &str, timeout: Duration, mut cond: impl FnMut() -> Result<bool>) -> Result<()> {
    let deadline = Instant::now() + timeout;
    loop {
        if cond()? {
            return Ok(());
        }
        if Instant::now() > deadline {
            bail!("timed out after {timeout:?} waiting for {what}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Sends `sig` ("INT", "TERM", "KILL") to `pid` with kill(1).
fn send(pid: u32, sig: &str) -> Result<()> {
    let st = Command::new("kill").arg(format!("-{sig}")).arg(pid.to_string()).status().context("running kill")?;
    if !st.success() {
        bail!("kill -{sig} {pid} failed");
    }
    Ok(())
}

impl Run {
    /// A fresh directory target/test-runs/<name>-<pid> and no processes yet.
    pub fn new(name: &str) -> Result<Self> {
        Ok(Self { dir: crate::temp_dir(name)?, procs: Vec::new(), keep_dir: false })
    }

    /// Processes whose logs go to `dir`, which stays after the test.
    pub fn in_dir(dir: &Path) -> Self {
        Self { dir: dir.to_owned(), procs: Vec::new(), keep_dir: true }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Writes `bytes` to `name` in the test directory; returns the path.
    pub fn write(&self, name: &str, bytes: &[u8]) -> Result<PathBuf> {
        let p = self.dir.join(name);
        std::fs::write(&p, bytes).with_context(|| format!("writing {}", p.display()))?;
        Ok(p)
    }

    /// Starts `macfn <args>` as `name` in ROS domain `domain`, its output in `<name>.log`.
    pub fn macfn(&mut self, name: &str, domain: u16, args: &[&str]) -> Result<()> {
        let bin = crate::macfn_bin()?;
        self.spawn(name, &bin, args, &[("ROS_DOMAIN_ID", domain.to_string())])
    }

    /// Starts `program <args>` as `name` with `env`, its output in `<name>.log`.
    pub fn spawn(&mut self, name: &str, program: &Path, args: &[impl AsRef<OsStr>], env: &[(&str, String)]) -> Result<()> {
        self.start(name, program, args, env, false).map(|_| ())
    }

    fn start(&mut self, name: &str, program: &Path, args: &[impl AsRef<OsStr>], env: &[(&str, String)], piped: bool) -> Result<&mut Child> {
        if self.procs.iter().any(|p| p.name == name) {
            bail!("a process named {name} is already part of this test");
        }
        let log = self.dir.join(format!("{name}.log"));
        let out = std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
        let mut cmd = Command::new(program);
        cmd.args(args)
            .env("ROS_DISTRO", "jazzy")
            .env("MACFN_TOPICS", crate::root().join("msgs/topics.toml"))
            .current_dir(crate::root())
            .stderr(Stdio::from(out.try_clone()?));
        for (k, v) in env {
            cmd.env(k, v);
        }
        if piped {
            cmd.stdin(Stdio::piped()).stdout(Stdio::piped());
        } else {
            cmd.stdin(Stdio::null()).stdout(Stdio::from(out));
        }
        let child = cmd.spawn().with_context(|| format!("cannot start {name} ({})", program.display()))?;
        // A launcher (or `macfn experiment`, which runs launchers) stops its children on SIGINT.
        let gentle = args.first().is_some_and(|a| a.as_ref() == "launch" || a.as_ref() == "experiment");
        self.procs.push(Proc { name: name.to_owned(), child, log, gentle });
        Ok(&mut self.procs.last_mut().expect("just pushed").child)
    }

    fn get(&mut self, name: &str) -> Result<&mut Proc> {
        match self.procs.iter_mut().find(|p| p.name == name) {
            Some(p) => Ok(p),
            None => bail!("no process named {name} in this test"),
        }
    }

    /// The process id of `name`.
    pub fn pid(&mut self, name: &str) -> Result<u32> {
        Ok(self.get(name)?.child.id())
    }

    /// The log of `name` so far.
    pub fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.join(format!("{name}.log"))).unwrap_or_default()
    }

    /// Every log of the test, for failure messages.
    pub fn logs(&self) -> String {
        self.procs.iter().map(|p| format!("--- {}.log ---\n{}\n", p.name, std::fs::read_to_string(&p.log).unwrap_or_default())).collect()
    }

    /// Sync point: waits until the log of `name` contains `needle` (failing early if `name` exits).
    pub fn wait_log(&mut self, name: &str, needle: &str, timeout: Duration) -> Result<()> {
        let log = self.get(name)?.log.clone();
        let r = wait_until(&format!("{needle:?} in {name}.log"), timeout, || {
            if std::fs::read_to_string(&log).unwrap_or_default().contains(needle) {
                return Ok(true);
            }
            match self.get(name)?.child.try_wait()? {
                Some(st) => bail!("{name} exited ({st}) before logging {needle:?}"),
                None => Ok(false),
            }
        });
        r.with_context(|| self.logs())
    }

    /// Sends `sig` to `name`.
    pub fn signal(&mut self, name: &str, sig: &str) -> Result<()> {
        let pid = self.pid(name)?;
        send(pid, sig)
    }

    /// Waits (at most `timeout`) for `name` to exit and forgets it; returns its status.
    pub fn wait_exit(&mut self, name: &str, timeout: Duration) -> Result<ExitStatus> {
        let mut status = None;
        let r = wait_until(&format!("{name} to exit"), timeout, || {
            status = self.get(name)?.child.try_wait()?;
            Ok(status.is_some())
        });
        r.with_context(|| self.logs())?;
        self.procs.retain(|p| p.name != name);
        Ok(status.expect("exited"))
    }

    /// Sends `sig` to `name` and waits up to 15 s for its exit code (-1: killed by a signal).
    pub fn stop(&mut self, name: &str, sig: &str) -> Result<i32> {
        self.signal(name, sig)?;
        Ok(self.wait_exit(name, Duration::from_secs(15))?.code().unwrap_or(-1))
    }

    /// SIGKILL, then reaps `name`.
    pub fn kill(&mut self, name: &str) -> Result<()> {
        let p = self.get(name)?;
        p.child.kill()?;
        p.child.wait()?;
        self.procs.retain(|p| p.name != name);
        Ok(())
    }

    /// Panics if a process exited or a log reports a panic.
    pub fn assert_alive(&mut self) {
        for p in &mut self.procs {
            if let Ok(Some(st)) = p.child.try_wait() {
                panic!("{} exited with {st}:\n{}", p.name, std::fs::read_to_string(&p.log).unwrap_or_default());
            }
        }
        let logs = self.logs();
        assert!(!logs.contains("panicked"), "a process panicked:\n{logs}");
    }

    /// Runs the scenario player on `scenario` as `name`; `on_signal` is called for each
    /// `signal` op (the player goes on at once, or after the call with `op::signal_wait`).
    /// Returns the player's report; fails if the player failed or gave none.
    pub fn play_as(&mut self, name: &str, scenario: &Scenario, mut on_signal: impl FnMut(&mut Self, &str) -> Result<()>) -> Result<Report> {
        let path = self.write(&format!("{name}.json"), &serde_json::to_vec_pretty(&scenario.to_json())?)?;
        let python = crate::python()?;
        let script = crate::root().join("tests/py/player.py");
        let args = [script.as_os_str(), path.as_os_str()];
        let child = self.start(name, &python, &args, &[("MACFN_NAMESPACE", String::new())], true)?;
        let stdout = child.stdout.take().expect("piped");
        let mut stdin: Option<ChildStdin> = child.stdin.take();
        let rx = crate::stdout_lines(stdout);
        let deadline = Instant::now() + scenario.deadline;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let line = match rx.recv_timeout(left) {
                Ok(l) => l,
                Err(e) => bail!("the player gave no report ({e:?})\n{}", self.logs()),
            };
            if let Some(label) = line.strip_prefix("SIGNAL ") {
                on_signal(self, label)?;
                if let Some(s) = stdin.as_mut() {
                    // Read only by a `signal_wait` op; a player that went on ignores it.
                    let _ = writeln!(s, "go").and_then(|()| s.flush());
                }
            } else if let Some(r) = line.strip_prefix("REPORT ") {
                let v: serde_json::Value = serde_json::from_str(r).context("the player's report")?;
                drop(stdin);
                self.wait_exit(name, Duration::from_secs(30))?;
                if v["ok"] != true {
                    bail!("the player failed: {}\n{}", v["error"].as_str().unwrap_or("?"), self.logs());
                }
                return Ok(Report(v));
            }
        }
    }

    /// [`Run::play_as`] named "player".
    pub fn play(&mut self, scenario: &Scenario, on_signal: impl FnMut(&mut Self, &str) -> Result<()>) -> Result<Report> {
        self.play_as("player", scenario, on_signal)
    }

    /// Runs `macfn launch <file> --domain-id <domain>` as `name` until it exits (at most
    /// `limit`: then SIGINT, which stops its children, and an error); returns its exit code
    /// and output.
    pub fn launch(&mut self, name: &str, file: &Path, domain: u16, limit: Duration) -> Result<(i32, String)> {
        self.launch_with(name, file, domain, limit, &[])
    }

    /// [`Run::launch`] with more launcher arguments (`--set key=value`, ...).
    pub fn launch_with(&mut self, name: &str, file: &Path, domain: u16, limit: Duration, extra: &[&str]) -> Result<(i32, String)> {
        let bin = crate::macfn_bin()?;
        let python = crate::python()?;
        let domain = domain.to_string();
        let mut args = vec![OsStr::new("launch"), file.as_os_str(), OsStr::new("--domain-id"), OsStr::new(&domain)];
        args.extend(extra.iter().map(OsStr::new));
        self.spawn(name, &bin, &args, &[("MACFN_PYTHON", python.display().to_string())])?;
        match self.wait_exit(name, limit) {
            Ok(st) => Ok((st.code().unwrap_or(-1), self.log(name))),
            Err(_) => {
                let text = self.log(name);
                self.stop_gently(name);
                bail!("macfn launch ran past {limit:?}; its output:\n{text}")
            }
        }
    }

    /// SIGINT, up to 10 s, then SIGKILL; reaps.
    fn stop_gently(&mut self, name: &str) {
        if let Ok(p) = self.get(name) {
            let _ = send(p.child.id(), "INT");
            let deadline = Instant::now() + Duration::from_secs(10);
            while Instant::now() < deadline && matches!(p.child.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = p.child.kill();
            let _ = p.child.wait();
        }
        self.procs.retain(|p| p.name != name);
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        let gentle: Vec<String> = self.procs.iter().filter(|p| p.gentle).map(|p| p.name.clone()).collect();
        for name in gentle {
            self.stop_gently(&name);
        }
        for p in &mut self.procs {
            let _ = p.child.kill();
            let _ = p.child.wait();
        }
        if !self.keep_dir && !std::thread::panicking() {
            std::fs::remove_dir_all(&self.dir).ok();
        }
    }
}
