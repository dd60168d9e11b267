//! `macfn`: the one user-facing binary of the stack.
//!
//! simulator -> topics -> bag -> trainer -> weights -> agent nodes:
//! `macfn agent` (one per agent), `macfn record` (bags), `macfn train`
//! (centralised learning and deployment), `macfn launch` (a whole run from one
//! file), `macfn bag info` (what a bag holds).

mod agent;
mod bridge_client;
mod diagnostics;
mod eval;
mod experiment;
mod launch;
mod record;
mod ros;
mod train;

use clap::{Parser, Subcommand};
use macfn_msgs::{
    contract::{self, Contract},
    rosargs,
};
use tracing_subscriber::EnvFilter;

#[derive(Parser)]
#[command(
    name = "macfn",
    version,
    about = "MACFN multi-agent continuous GFlowNets on ROS 2: agent nodes, recorder, trainer, launcher",
    long_about = "MACFN multi-agent continuous GFlowNets on ROS 2.\n\n\
        Every ROS process honours ROS_DOMAIN_ID, MACFN_NAMESPACE (or --namespace): the run's topics and nodes\n\
        move under that namespace, so several runs can share a domain, and MACFN_AGENT_NAMESPACE (or\n\
        --agent-namespace, e.g. /robot_{i}): agent i's own topics and node move under it, one namespace per\n\
        robot. /diagnostics stays absolute. Logs go to stderr; set RUST_LOG\n\
        (e.g. RUST_LOG=debug) for more.\n\
        Topics and QoS: msgs/README.md. A whole run: `macfn launch launch/demo.toml`.\n\n\
        The nodes (agent, record, train) also take the standard ROS 2 block at the end of the command line:\n\
        --ros-args [-r from:=to | -r __ns:=/ns | -r __node:=name | -p name:=value | --params-file FILE | --log-level LEVEL]... [--]\n\
        (README.md, \"ROS 2 interop\")."
)]
struct Cli {
    /// Namespace of the run (e.g. /team_a): the run's topics and nodes move under it (and the
    /// agents' own, unless --agent-namespace puts them elsewhere; /diagnostics stays).
    /// Default: MACFN_NAMESPACE, else none. The launcher and `macfn eval` pass it to their
    /// children.
    #[arg(long, global = true, env = "MACFN_NAMESPACE")]
    namespace: Option<String>,
    /// Namespace of agent i's own topics (observation, action, policy, status) and node, with
    /// {i} for the index, e.g. /robot_{i}: one namespace per robot, the run's topics (task,
    /// episode, command, bag, state, reward, clock) staying where --namespace puts them.
    /// Default: MACFN_AGENT_NAMESPACE, else the run's namespace. Every process of a run needs
    /// the same; the launcher passes it to its children. An agent node started with
    /// `--ros-args -r __ns:=/robot_3` serves its topics under /robot_3.
    #[arg(long, global = true, env = "MACFN_AGENT_NAMESPACE")]
    agent_namespace: Option<String>,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run one agent's decentralised policy node (reads only its own agent_<id>/observation).
    Agent(agent::AgentArgs),
    /// Record the run's topics into rosbag2-layout MCAP files.
    Record(record::RecordArgs),
    /// Train the flow networks centrally: the collect-train-deploy loop over ROS 2, or offline from bags (--bags).
    Train(train::TrainArgs),
    /// Evaluate trained weights against the bridge: greedy return, diversity, distance to the reward-proportional target.
    Eval(eval::EvalArgs),
    /// Start (part of) a run from a launch file and stop it cleanly.
    Launch(launch::LaunchArgs),
    /// The paper's comparison: run a grid of launches (resumable), export it for GNU parallel or Slurm, report it.
    Experiment {
        #[command(subcommand)]
        command: experiment::ExperimentCmd,
    },
    /// Inspect bags.
    Bag {
        #[command(subcommand)]
        command: BagCmd,
    },
}

#[derive(Subcommand)]
enum BagCmd {
    /// Topics, types, counts, duration, episodes, task metadata, and whether the file was closed properly.
    Info {
        /// MCAP files, or rosbag2 bag directories (the recorder's --out: metadata.yaml and the files it lists).
        #[arg(required = true)]
        files: Vec<std::path::PathBuf>,
    },
}

fn main() -> std::process::ExitCode {
    let fail = |e: &dyn std::fmt::Display| {
        eprintln!("error: {e}");
        std::process::ExitCode::from(2)
    };
    // The ROS block goes to rosargs; clap never sees it.
    let (argv, ros_args) = match rosargs::split(std::env::args_os()) {
        Ok(v) => v,
        Err(e) => return fail(&format!("{e:#}")),
    };
    let cli = Cli::parse_from(argv);
    let default_node = match &cli.command {
        Cmd::Agent(a) => Some(agent::node_name(a.id)),
        Cmd::Record(_) => Some(record::NODE_NAME.to_owned()),
        Cmd::Train(_) => Some(train::NODE_NAME.to_owned()),
        Cmd::Eval(_) | Cmd::Launch(_) | Cmd::Experiment { .. } | Cmd::Bag { .. } => None,
    };
    if default_node.is_none() && !ros_args.is_empty() {
        return fail(&"--ros-args: only the nodes (macfn agent, record, train) take a ROS argument block");
    }
    // The run's namespace, read once here: --namespace, else MACFN_NAMESPACE (clap's env), checked.
    let namespace = match cli.namespace.as_deref().map(contract::parse_namespace).transpose() {
        Ok(ns) => ns.filter(|ns| !ns.is_empty()),
        Err(e) => return fail(&format!("{}{e}", if std::env::var_os(contract::NAMESPACE_ENV).is_some() { "MACFN_NAMESPACE: " } else { "" })),
    };
    let agents = match cli.agent_namespace.as_deref().map(contract::parse_agent_namespace).transpose() {
        Ok(p) => p.unwrap_or_default(),
        Err(e) => return fail(&format!("{}{e}", if std::env::var_os(contract::AGENT_NAMESPACE_ENV).is_some() { "MACFN_AGENT_NAMESPACE: " } else { "" })),
    };
    let c = match Contract::new(namespace.as_deref().unwrap_or("")) {
        Ok(c) => c.with_agents(&agents),
        Err(e) => return fail(&e),
    };
    // The node's identity: `__node:=`/`__ns:=` win over the default name and namespace (an
    // agent's: its own namespace; the others': the run's).
    let default_ns = match &cli.command {
        Cmd::Agent(a) => c.agent_namespace(a.id),
        _ => c.namespace().to_owned(),
    };
    let identity = match ros_args.identity(default_node.as_deref().unwrap_or("macfn"), &default_ns) {
        Ok(id) => id,
        Err(e) => return fail(&format!("--ros-args: {e:#}")),
    };
    // An agent node's own topics are relative names: they follow its node's namespace.
    let c = match &cli.command {
        Cmd::Agent(_) => c.with_agents(&identity.namespace),
        _ => c,
    };
    // RustDDS logs every discovery event, and errors at shutdown that are not ours; RUST_LOG=rustdds=info shows them.
    // --ros-args --log-level wins over RUST_LOG.
    let directives = match ros_args.log_directives(&identity.name) {
        Some(d) => d,
        None => std::env::var("RUST_LOG").unwrap_or_else(|_| rosargs::DEFAULT_LOG.to_owned()),
    };
    let filter = match EnvFilter::try_new(&directives) {
        Ok(f) => f,
        Err(_) if ros_args.log_levels.is_empty() => EnvFilter::new(rosargs::DEFAULT_LOG),
        Err(e) => return fail(&format!("--ros-args --log-level: {directives:?} is not a valid filter: {e}")),
    };
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .init();
    // The ROS environment, read once here.
    let env = |k: &str| std::env::var(k).ok();
    let discovery = match ros::Discovery::from_env_values(
        env("ROS_AUTOMATIC_DISCOVERY_RANGE").as_deref(),
        env("ROS_STATIC_PEERS").as_deref(),
        env("ROS_LOCALHOST_ONLY").as_deref(),
    ) {
        Ok(d) => d,
        Err(e) => return fail(&e),
    };
    let setup = || -> anyhow::Result<ros::RosSetup> {
        Ok(ros::RosSetup { domain: ros::domain_id_from_env()?, discovery, identity: identity.clone(), args: ros_args.clone() })
    };
    let result = match cli.command {
        Cmd::Agent(a) => setup().and_then(|s| agent::run(a, &c, &s)).map(|()| 0),
        Cmd::Record(a) => setup().and_then(|s| record::run(a, &c, &s)).map(|()| 0),
        Cmd::Train(a) => setup().and_then(|s| train::run(a, &c, &s)).map(|()| 0),
        Cmd::Launch(a) => launch::run(a, namespace.as_deref(), cli.agent_namespace.is_some().then_some(agents.as_str())),
        Cmd::Experiment { .. } if namespace.is_some() => Err(anyhow::anyhow!(
            "macfn experiment gives every run its own namespace (/exp_<grid>/<task>_n<N>/<method>/seed<s>); drop --namespace / MACFN_NAMESPACE"
        )),
        Cmd::Experiment { command } => experiment::run(command),
        Cmd::Eval(_) if discovery != ros::Discovery::Subnet => {
            Err(anyhow::anyhow!("macfn eval does not apply ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (only the nodes do); unset it"))
        }
        Cmd::Eval(a) => eval::run(a, &c).map(|()| 0),
        Cmd::Bag { command: BagCmd::Info { files } } => bag_info(&files, &c),
    };
    match result {
        Ok(code) => std::process::ExitCode::from(code as u8),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(1)
        }
    }
}

fn bag_info(files: &[std::path::PathBuf], c: &Contract) -> anyhow::Result<i32> {
    let mut code = 0;
    // A rosbag2 bag directory stands for the files its metadata.yaml lists.
    let mut expanded = Vec::new();
    for f in files {
        match macfn_bags::bag_files(f) {
            Ok(list) if f.is_dir() => {
                println!("Bag directory: {} ({} files in metadata.yaml)\n", f.display(), list.len());
                expanded.extend(list);
            }
            Ok(list) => expanded.extend(list),
            Err(e) => {
                eprintln!("error: {e}");
                code = 1;
            }
        }
    }
    for f in &expanded {
        match macfn_bags::bag_info_with(f, c) {
            Ok(info) => println!("{info}"),
            Err(e) => {
                eprintln!("error: {e}");
                code = 1;
            }
        }
    }
    Ok(code)
}
