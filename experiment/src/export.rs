//! A grid as jobs for an existing scheduler: every run is independent, so each job is
//! `macfn experiment run <grid> --only <its run>` (which skips it when finished and resumes
//! it when interrupted) with the run's own `ROS_DOMAIN_ID`.
//!
//! - [`parallel`]: a GNU parallel command list, one line per run (`parallel -j 2 < jobs.txt`).
//! - [`slurm`]: a Slurm array script, `#SBATCH --array=0-(n-1)`; the array task id picks
//!   the run and its domain.
//!
//! Runs that share a domain (more runs than domains in the block) stay apart by their
//! namespaces (`RunSpec::namespace`); the domain block spreads the DDS discovery traffic.

use std::path::{Path, PathBuf};

use crate::grid::RunSpec;

/// Where the jobs run and what they call.
#[derive(Clone, Debug)]
pub struct Jobs {
    /// The repository root (every job `cd`s there first).
    pub root: PathBuf,
    /// The `macfn` binary.
    pub macfn: PathBuf,
    /// The grid file, as the jobs name it (relative to `root` or absolute).
    pub grid: PathBuf,
    /// The runs directory, as the jobs name it.
    pub runs_dir: PathBuf,
    /// The jobs' `--results` (the report's folder whose finished copies are skipped, or "none").
    pub results: String,
}

/// `s` quoted for a POSIX shell (single quotes; a quote inside as '\'').
pub fn shell_quote(s: &str) -> String {
    if !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "/._-=:+,@%".contains(c)) {
        return s.to_owned();
    }
    format!("'{}'", s.replace('\'', r"'\''"))
}

fn q(p: &Path) -> String {
    shell_quote(&p.display().to_string())
}

impl Jobs {
    /// The command of a run up to its id (`--only ID` follows; no progress bars).
    fn run_prefix(&self) -> String {
        format!(
            "{} experiment run {} --runs-dir {} --results {} --no-progress --only",
            q(&self.macfn),
            q(&self.grid),
            q(&self.runs_dir),
            shell_quote(&self.results)
        )
    }
}

/// One line per run: `cd ROOT && ROS_DOMAIN_ID=D macfn experiment run GRID --runs-dir R --results X --no-progress --only ID`.
pub fn parallel(jobs: &Jobs, runs: &[RunSpec]) -> String {
    let mut out = String::new();
    for r in runs {
        out.push_str(&format!("cd {} && ROS_DOMAIN_ID={} {} {}\n", q(&jobs.root), r.domain, jobs.run_prefix(), shell_quote(&r.id)));
    }
    out
}

/// A Slurm array script over `runs` (`name`: the job's name).
pub fn slurm(jobs: &Jobs, runs: &[RunSpec], name: &str) -> String {
    let n = runs.len();
    let mut s = String::new();
    s.push_str("#!/bin/bash\n");
    s.push_str(&format!("# The grid {} as a Slurm array: one task per run ({n} runs).\n", jobs.grid.display()));
    s.push_str("# Made by `macfn experiment export --format slurm`; submit from the repository root with `sbatch <this file>`\n");
    s.push_str("# (its log paths are relative to where you submit).\n");
    s.push_str("# Each task runs `macfn experiment run --only <its run>`: a finished run is skipped, an\n");
    s.push_str("# interrupted one (scancel sends SIGTERM, passed on as SIGINT) resumes from its checkpoint.\n");
    s.push_str("# A run is a bridge, one agent process per agent, a recorder and the trainer: give it a few cores.\n");
    s.push_str(&format!("#SBATCH --job-name={}\n", shell_quote(name)));
    s.push_str(&format!("#SBATCH --array=0-{}\n", n.saturating_sub(1)));
    s.push_str("#SBATCH --cpus-per-task=4\n");
    s.push_str(&format!("#SBATCH --output={}/slurm-%A_%a.log\n", q(&jobs.runs_dir)));
    s.push_str("set -euo pipefail\n");
    s.push_str("runs=(\n");
    for r in runs {
        s.push_str(&format!("  {}\n", shell_quote(&r.id)));
    }
    s.push_str(")\n");
    let domains: Vec<String> = runs.iter().map(|r| r.domain.to_string()).collect();
    s.push_str(&format!("domains=({})\n", domains.join(" ")));
    s.push_str("task=${SLURM_ARRAY_TASK_ID:?not inside a Slurm array job}\n");
    s.push_str(&format!("cd {}\n", q(&jobs.root)));
    s.push_str("export ROS_DOMAIN_ID=\"${domains[$task]}\"\n");
    s.push_str(&format!("exec {} \"${{runs[$task]}}\"\n", jobs.run_prefix()));
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;

    fn jobs() -> Jobs {
        Jobs {
            root: "/home/u/macfn repo".into(),
            macfn: "/home/u/macfn repo/target/release/macfn".into(),
            grid: "experiments/t.toml".into(),
            runs_dir: "runs".into(),
            results: "none".into(),
        }
    }

    const GRID: &str = r#"
name = "t"
methods = ["macfn", "iddpg"]
seeds = [0, 1]
domains = { base = 100, count = 2 }
budget = { rounds = 2 }
[[task]]
task = "food-collection-sparse"
launch = "launch/food-collection-sparse.toml"
agents = [3, 4]
"#;

    #[test]
    fn quoting_survives_spaces_and_quotes() {
        assert_eq!(shell_quote("small/food-n3/macfn/seed0"), "small/food-n3/macfn/seed0");
        assert_eq!(shell_quote("a b"), "'a b'");
        assert_eq!(shell_quote("it's"), r"'it'\''s'");
        assert_eq!(shell_quote(""), "''");
    }

    #[test]
    fn parallel_has_one_line_per_run_each_with_its_domain() {
        let g = Grid::parse(Path::new("t.toml"), GRID).unwrap();
        let runs = g.expand();
        let text = parallel(&jobs(), &runs);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 8, "2 N x 2 methods x 2 seeds: {text}");
        assert_eq!(
            lines[0],
            "cd '/home/u/macfn repo' && ROS_DOMAIN_ID=100 '/home/u/macfn repo/target/release/macfn' experiment run experiments/t.toml \
             --runs-dir runs --results none --no-progress --only t/food-collection-sparse-n3/macfn/seed0"
        );
        assert!(lines[1].contains("ROS_DOMAIN_ID=101 ") && lines[1].ends_with("--only t/food-collection-sparse-n3/macfn/seed1"), "{}", lines[1]);
        assert!(lines[7].contains("ROS_DOMAIN_ID=101 ") && lines[7].ends_with("--only t/food-collection-sparse-n4/iddpg/seed1"), "{}", lines[7]);
        for (line, r) in lines.iter().zip(&runs) {
            assert!(line.ends_with(&format!("--only {}", r.id)));
        }
    }

    #[test]
    fn slurm_array_covers_every_run_and_picks_run_and_domain_by_task_id() {
        let g = Grid::parse(Path::new("t.toml"), GRID).unwrap();
        let runs = g.expand();
        let s = slurm(&jobs(), &runs, "macfn-t");
        assert!(s.starts_with("#!/bin/bash\n"));
        assert!(s.contains("\n#SBATCH --array=0-7\n"), "{s}");
        assert!(s.contains("\n#SBATCH --job-name=macfn-t\n"));
        assert!(s.contains("\ndomains=(100 101 100 101 100 101 100 101)\n"), "{s}");
        let listed: Vec<&str> = s.lines().skip_while(|l| *l != "runs=(").skip(1).take_while(|l| *l != ")").map(str::trim).collect();
        assert_eq!(listed, runs.iter().map(|r| r.id.as_str()).collect::<Vec<_>>());
        assert!(s.contains("export ROS_DOMAIN_ID=\"${domains[$task]}\"\n"));
        assert!(
            s.contains(
                "exec '/home/u/macfn repo/target/release/macfn' experiment run experiments/t.toml --runs-dir runs --results none --no-progress --only \"${runs[$task]}\"\n"
            ),
            "{s}"
        );
    }

    /// The script is valid bash and picks the right run: run it with a stand-in `macfn`
    /// (a script printing its domain and arguments) for array task 5.
    #[test]
    fn slurm_script_runs_under_bash_for_one_task_id() {
        let dir = std::env::temp_dir().join(format!("macfn-exp-slurm-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let fake = dir.join("macfn");
        std::fs::write(&fake, "#!/bin/sh\necho \"domain=$ROS_DOMAIN_ID pwd=$(pwd) $*\"\n").unwrap();
        std::fs::set_permissions(&fake, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
        let g = Grid::parse(Path::new("t.toml"), GRID).unwrap();
        let runs = g.expand();
        let j = Jobs { root: dir.clone(), macfn: fake, grid: "experiments/t.toml".into(), runs_dir: "runs".into(), results: "none".into() };
        let script = dir.join("job.sh");
        std::fs::write(&script, slurm(&j, &runs, "t")).unwrap();
        let out = std::process::Command::new("bash").arg(&script).env("SLURM_ARRAY_TASK_ID", "5").output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8(out.stdout).unwrap();
        assert_eq!(
            text.trim(),
            format!("domain=101 pwd={} experiment run experiments/t.toml --runs-dir runs --results none --no-progress --only {}", dir.display(), runs[5].id)
        );
        let out = std::process::Command::new("bash").arg(&script).env_remove("SLURM_ARRAY_TASK_ID").output().unwrap();
        assert!(!out.status.success(), "outside an array job the script refuses to run");
        std::fs::remove_dir_all(&dir).ok();
    }
}
