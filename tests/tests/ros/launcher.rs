//! `macfn launch` with plain processes (no ROS; the domain ids here are only printed): the domain and namespace reach every child,
//! output is prefixed, a failing child stops the rest and is named, `--only`
//! starts one role, and a finished main process ends the run cleanly.

use std::process::Command;

use macfn_tests::{macfn_bin, temp_dir};

fn launch(file_text: &str, extra: &[&str]) -> anyhow::Result<(i32, String, String, std::path::PathBuf)> {
    let dir = temp_dir(&format!("launcher-{}", extra.join("-").replace(['-', ' '], "")))?;
    let file = dir.join("run.toml");
    std::fs::write(&file, file_text.replace("{dir}", &dir.display().to_string()))?;
    // The caller's ROS_DOMAIN_ID would beat the file's domain_id (launch's precedence): none here.
    let out = Command::new(macfn_bin()?).arg("launch").arg(&file).args(extra).env_remove("ROS_DOMAIN_ID").output()?;
    Ok((out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into(), dir))
}

const FILE: &str = r#"
[run]
name = "t"
run_dir = "{dir}/run"
domain_id = 33
namespace = "/team_a"
stop_grace_s = 2.0
[[process]]
name = "sleeper_{i}"
role = "agents"
count = 2
command = ["sh", "-c", "echo domain=$ROS_DOMAIN_ID ns=$MACFN_NAMESPACE id={i}; touch {dir}/up_{i}; exec sleep 30"]
[[process]]
name = "worker"
role = "trainer"
main = true
# Ends (with {code}) as soon as both sleepers have printed their line and marked it with a
# file (a sync point; it gives up after 10 s with 9).
command = ["sh", "-c", "for t in $(seq 1000); do if [ -e {dir}/up_0 ] && [ -e {dir}/up_1 ]; then echo working; exit {code}; fi; sleep 0.01; done; exit 9"]
"#;

#[test]
fn a_failing_child_stops_the_run_and_is_named() -> anyhow::Result<()> {
    let (code, out, err, _) = launch(&FILE.replace("{code}", "3"), &[])?;
    assert_eq!(code, 1, "stderr: {err}");
    assert!(out.contains("[sleeper_0] domain=33 ns=/team_a id=0") && out.contains("[sleeper_1] domain=33 ns=/team_a id=1"), "{out}");
    assert!(out.contains("[worker] working"), "the worker did not see both sleepers start: {out}");
    assert!(err.contains("run failed: worker exited with exit status: 3"), "{err}");
    Ok(())
}

#[test]
fn the_main_process_finishing_ends_the_run() -> anyhow::Result<()> {
    let start = std::time::Instant::now();
    let (code, out, err, _) = launch(&FILE.replace("{code}", "0"), &["--domain-id", "34", "--namespace", "/team_b"])?;
    assert_eq!(code, 0, "stderr: {err}");
    assert!(out.contains("[worker] working") && out.contains("domain=34 ns=/team_b"), "{out}");
    assert!(start.elapsed().as_secs() < 20, "the sleepers were not stopped");
    Ok(())
}

#[test]
fn only_starts_the_processes_of_one_role() -> anyhow::Result<()> {
    let file = FILE.replace("{code}", "0").replace("exec sleep 30", "exit 0");
    let (code, out, err, _) = launch(&file, &["--only", "agents"])?;
    assert_eq!(code, 0, "stderr: {err}");
    assert!(out.contains("[sleeper_1]") && !out.contains("[worker]"), "{out}");
    let (code, _, err, _) = launch(&file, &["--only", "nobody"])?;
    assert_ne!(code, 0);
    assert!(err.contains("no process has that role"), "{err}");
    let (code, _, err, _) = launch(&file, &["--namespace", "team a"])?;
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("namespace \"team a\" does not start with '/'"), "{err}");
    Ok(())
}

#[test]
fn the_callers_domain_beats_the_files_and_a_bad_grace_is_refused() -> anyhow::Result<()> {
    let dir = temp_dir("launcher-precedence")?;
    let file = dir.join("run.toml");
    let text = FILE.replace("{code}", "0").replace("exec sleep 30", "exit 0").replace("{dir}", &dir.display().to_string());
    std::fs::write(&file, &text)?;
    let run = |env: &[(&str, &str)], extra: &[&str]| -> anyhow::Result<(i32, String, String)> {
        let mut cmd = Command::new(macfn_bin()?);
        cmd.arg("launch").arg(&file).args(extra).args(["--only", "agents"]).env_remove("ROS_DOMAIN_ID").envs(env.iter().copied());
        let out = cmd.output()?;
        Ok((out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into()))
    };
    let (code, out, err) = run(&[("ROS_DOMAIN_ID", "57")], &[])?;
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("[sleeper_0] domain=57"), "the caller's ROS_DOMAIN_ID must beat the file's 33: {out}");
    assert!(err.contains("ROS_DOMAIN_ID=57"), "the launcher prints the domain in use: {err}");
    let (code, out, err) = run(&[("ROS_DOMAIN_ID", "57")], &["--domain-id", "58"])?;
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("[sleeper_0] domain=58"), "{out}");
    std::fs::write(&file, text.replace("stop_grace_s = 2.0", "stop_grace_s = inf"))?;
    let (code, _, err) = run(&[], &[])?;
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("run.stop_grace_s = inf must be a finite number of seconds"), "{err}");
    Ok(())
}

/// `respawn = true`: a process that fails (here: killed by SIGKILL, then an exit code) is
/// started again after its delay, the run goes on and finishes cleanly; beyond `respawn_max`
/// its failure ends the run and is named.
const RESPAWN: &str = r#"
[run]
name = "t"
run_dir = "{dir}/run"
domain_id = 33
stop_grace_s = 2.0
[[process]]
name = "flaky"
role = "agents"
respawn = true
respawn_delay_s = 0.1
respawn_max = {max}
# Start k (counted in a file): the first kills itself with SIGKILL, the second exits 4, the
# third and later mark themselves up and stay.
command = ["sh", "-c", "n=$(cat {dir}/starts 2>/dev/null || echo 0); n=$((n + 1)); echo $n > {dir}/starts; echo start $n; if [ $n = 1 ]; then kill -9 $$; fi; if [ $n = 2 ]; then exit 4; fi; touch {dir}/up; exec sleep 30"]
[[process]]
name = "worker"
role = "trainer"
main = true
# Ends as soon as the flaky process is up for good (it gives up after 10 s with 9).
command = ["sh", "-c", "for t in $(seq 1000); do if [ -e {dir}/up ]; then echo working; exit 0; fi; sleep 0.01; done; exit 9"]
"#;

#[test]
fn a_failing_process_with_respawn_is_started_again_up_to_its_limit() -> anyhow::Result<()> {
    // (Each call its own `--set`: the directory is named after the arguments.)
    let (code, out, err, dir) = launch(&RESPAWN.replace("{max}", "5"), &["--set", "case=respawn"])?;
    assert_eq!(code, 0, "stdout: {out}\nstderr: {err}");
    assert!(err.contains("[launch] flaky failed (signal: 9 (SIGKILL)); respawning it in 0.1 s (1 of 5)"), "{err}");
    assert!(err.contains("[launch] flaky failed (exit status: 4); respawning it in 0.1 s (2 of 5)"), "{err}");
    assert!(err.contains("[launch] flaky respawned (pid ") && err.contains("respawn 2 of 5)"), "{err}");
    assert!(out.contains("[flaky] start 3") && out.contains("[worker] working"), "{out}");
    assert_eq!(std::fs::read_to_string(dir.join("starts"))?.trim(), "3");
    // At most one respawn: the second failure ends the run, named.
    let (code, _, err, dir) = launch(&RESPAWN.replace("{max}", "1"), &["--set", "case=limit"])?;
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("respawning it in 0.1 s (1 of 1)") && err.contains("run failed: flaky exited with exit status: 4"), "{err}");
    assert_eq!(std::fs::read_to_string(dir.join("starts"))?.trim(), "2");
    // A bad delay is refused before anything starts.
    let (code, _, err, dir) = launch(&RESPAWN.replace("{max}", "1").replace("respawn_delay_s = 0.1", "respawn_delay_s = -1.0"), &["--set", "case=delay"])?;
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("process flaky: respawn_delay_s = -1 must be a finite number of seconds >= 0"), "{err}");
    assert!(!dir.join("starts").exists(), "a process started before the refusal");
    Ok(())
}
