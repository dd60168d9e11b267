//! The one place that touches the ROS client: a node on `ros2-client` in the
//! domain given by `ROS_DOMAIN_ID`, its spinner thread, and publishers and
//! subscriptions of the run's contract topics, named and QoS'd by the contract
//! (`msgs/topics.toml`) from their [`Topic`] key.

use std::{collections::BTreeMap, time::Duration};

use anyhow::{bail, Context as _, Result};
use macfn_msgs::{
    contract::{Contract, Topic, TopicQos},
    ros::RosMessage,
};
use ros2_client::{
    dds::rustdds::DomainParticipantBuilder,
    qos::{Durability, History, WhenFull},
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, ParameterValue, Publisher, QosProfile, Subscription,
};
use serde::{de::DeserializeOwned, Serialize};

use macfn_msgs::rosargs::{NodeIdentity, ParamValue, RosArgs};

/// The domain id from `ROS_DOMAIN_ID` (0 when unset), as every ROS 2 process reads it.
/// ros2-client does not read the variable itself.
pub fn domain_id_from_env() -> Result<u16> {
    Ok(domain_id_in_env()?.unwrap_or(0))
}

/// `ROS_DOMAIN_ID` if set (and not empty), checked.
pub fn domain_id_in_env() -> Result<Option<u16>> {
    match std::env::var("ROS_DOMAIN_ID") {
        Ok(s) if !s.trim().is_empty() => {
            let id: u16 = s.trim().parse().with_context(|| format!("ROS_DOMAIN_ID={s:?} is not a number"))?;
            if id > 232 {
                bail!("ROS_DOMAIN_ID={id} is out of range (0-232; 0-101 is the safe range)");
            }
            Ok(Some(id))
        }
        _ => Ok(None),
    }
}

/// How the environment asks DDS discovery to reach peers (`ROS_AUTOMATIC_DISCOVERY_RANGE`,
/// `ROS_STATIC_PEERS`, the older `ROS_LOCALHOST_ONLY`), as far as RustDDS can honour it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Discovery {
    /// SUBNET and SYSTEM_DEFAULT (and unset): multicast discovery on every interface, plus
    /// RustDDS's SPDP announcements to the well-known localhost ports.
    #[default]
    Subnet,
    /// LOCALHOST: only the loopback interface is used for multicast and advertised locators.
    Localhost,
}

impl Discovery {
    /// The discovery the three variables ask for (their values, unset as `None`); an error
    /// names a value RustDDS cannot honour.
    pub fn from_env_values(range: Option<&str>, static_peers: Option<&str>, localhost_only: Option<&str>) -> Result<Self> {
        if let Some(peers) = static_peers.map(str::trim).filter(|p| !p.is_empty()) {
            bail!(
                "ROS_STATIC_PEERS={peers:?} cannot be honoured: RustDDS (0.15) has no list of initial unicast peers; \
                 unset it (discovery then uses multicast and the localhost ports)"
            );
        }
        match range.map(str::trim).filter(|r| !r.is_empty()) {
            None => match localhost_only.map(str::trim) {
                Some("1") => Ok(Self::Localhost),
                _ => Ok(Self::Subnet),
            },
            Some("SUBNET") | Some("SYSTEM_DEFAULT") => Ok(Self::Subnet),
            Some("LOCALHOST") => Ok(Self::Localhost),
            Some("OFF") => bail!(
                "ROS_AUTOMATIC_DISCOVERY_RANGE=OFF cannot be honoured: RustDDS always runs participant discovery \
                 (isolate the run with its own ROS_DOMAIN_ID instead)"
            ),
            Some(other) => bail!("ROS_AUTOMATIC_DISCOVERY_RANGE={other:?} is not one of SUBNET, LOCALHOST, OFF, SYSTEM_DEFAULT"),
        }
    }
}

/// How this process's node joins ROS: the domain, the discovery range, the node's identity
/// and the `--ros-args` rules. Built once in `main` from the environment and the command line.
#[derive(Clone, Debug)]
pub struct RosSetup {
    pub domain: u16,
    pub discovery: Discovery,
    /// The node's name and namespace after `__node`/`__ns` (the namespace moves the node and,
    /// for an agent node, its own topics; the run's topics stay under the run's namespace).
    pub identity: NodeIdentity,
    pub args: RosArgs,
}

impl RosSetup {
    /// The parameter overrides for this node (`-p`, `--params-file`), by name.
    pub fn parameters(&self) -> Result<BTreeMap<String, ParamValue>> {
        Ok(self.args.parameters_for(&self.identity)?)
    }
}

/// A ROS parameter as ros2-client declares it.
pub fn to_ros_value(v: &ParamValue) -> ParameterValue {
    match v.clone() {
        ParamValue::Bool(b) => ParameterValue::Boolean(b),
        ParamValue::Integer(i) => ParameterValue::Integer(i),
        ParamValue::Double(d) => ParameterValue::Double(d),
        ParamValue::String(s) => ParameterValue::String(s),
        ParamValue::BoolArray(v) => ParameterValue::BooleanArray(v),
        ParamValue::IntegerArray(v) => ParameterValue::IntegerArray(v),
        ParamValue::DoubleArray(v) => ParameterValue::DoubleArray(v),
        ParamValue::StringArray(v) => ParameterValue::StringArray(v),
    }
}

/// Reliability of one subscription (the contract's topics are all reliable; a sensor-style
/// publisher may be best effort, and a reliable reader never matches it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reliability {
    Reliable,
    BestEffort,
}

/// A ROS 2 node with its spinner running on a background thread.
pub struct RosNode {
    pub node: Node,
    // Keeps the context alive for as long as the node.
    _context: Context,
    contract: Contract,
    /// Keep-last depth of the non-latched topics (the contract's).
    depth: usize,
    /// Remap rules and the identity they are expanded against (none for [`Self::in_domain`]).
    remaps: Option<(RosArgs, NodeIdentity)>,
}

impl RosNode {
    /// Creates a node in an explicit ROS domain.
    pub fn in_domain(domain: u16, contract: &Contract, name: &str) -> Result<Self> {
        let context = Context::with_options(ContextOptions::new().domain_id(domain))
            .with_context(|| format!("cannot create a DDS participant in ROS domain {domain}"))?;
        let namespace = if contract.namespace().is_empty() { "/" } else { contract.namespace() };
        Self::start(context, domain, contract, namespace, name, NodeOptions::new().enable_rosout(true), None)
    }

    /// Creates the node `setup` describes (its name, namespace, domain, discovery, remaps),
    /// declaring `parameters` as read-only ROS parameters (served by the parameter services:
    /// `ros2 param list/get`, rclpy's parameter client).
    pub fn create(setup: &RosSetup, contract: &Contract, parameters: Vec<(String, ParamValue)>) -> Result<Self> {
        let domain = setup.domain;
        let mut builder = DomainParticipantBuilder::new(domain);
        if setup.discovery == Discovery::Localhost {
            builder = builder.with_only_networks([std::net::IpAddr::V4(std::net::Ipv4Addr::LOCALHOST)]).same_host_loopback(true);
        }
        let participant = builder.build().with_context(|| format!("cannot create a DDS participant in ROS domain {domain}"))?;
        let context = Context::from_domain_participant(participant).with_context(|| format!("cannot create a ROS context in domain {domain}"))?;
        let mut options = NodeOptions::new().enable_rosout(setup.args.rosout.unwrap_or(true));
        let initial: BTreeMap<String, ParameterValue> = parameters.iter().map(|(n, v)| (n.clone(), to_ros_value(v))).collect();
        for (name, value) in &initial {
            options = options.declare_parameter(name, value.clone());
        }
        // Settings are read once at start: a change through set_parameters is refused, not
        // silently ignored (restart the node with -p instead).
        options = options.parameter_validator(Box::new(move |name: &str, value: &ParameterValue| match initial.get(name) {
            Some(v) if v == value => Ok(()),
            None if name == "use_sim_time" => Ok(()),
            _ => Err(format!("parameter {name} is read-only: this node reads its settings once at start (restart it with -p {name}:=...)")),
        }));
        let id = setup.identity.clone();
        let (name, namespace) = (id.name.clone(), if id.namespace.is_empty() { "/".to_owned() } else { id.namespace.clone() });
        Self::start(context, domain, contract, &namespace, &name, options, Some((setup.args.clone(), id)))
    }

    fn start(
        context: Context,
        domain: u16,
        contract: &Contract,
        namespace: &str,
        name: &str,
        options: NodeOptions,
        remaps: Option<(RosArgs, NodeIdentity)>,
    ) -> Result<Self> {
        let node_name = NodeName::new(namespace, name).map_err(|e| anyhow::anyhow!("bad node name {namespace}/{name}: {e}"))?;
        let mut node = context.new_node(node_name, options).map_err(|e| anyhow::anyhow!("cannot create node {name}: {e:?}"))?;
        let spinner = node.spinner().map_err(|e| anyhow::anyhow!("cannot create spinner: {e:?}"))?;
        std::thread::Builder::new()
            .name("ros-spinner".into())
            .spawn(move || match block_on(spinner.spin()) {
                Ok(Ok(())) => {}
                Ok(Err(e)) => tracing::warn!("ROS spinner stopped: {e:?}"),
                Err(e) => tracing::warn!("ROS spinner did not start: {e:#}"),
            })
            .context("cannot start the spinner thread")?;
        tracing::debug!(domain, node = name, namespace, "ROS node up");
        Ok(Self { node, _context: context, depth: contract.qos.depth, contract: contract.clone(), remaps })
    }

    /// The name a topic of the contract (or any fully qualified name) has on the wire: after
    /// the `-r from:=to` rules for this node.
    pub fn resolve(&self, topic: &str) -> String {
        match &self.remaps {
            Some((args, id)) => args.remap_topic(id, topic),
            None => topic.to_owned(),
        }
    }

    /// The resolved name of a contract topic (see [`Self::resolve`]).
    pub fn name(&self, topic: Topic) -> String {
        self.resolve(&self.contract.name(topic))
    }

    /// The run's contract.
    pub fn contract(&self) -> &Contract {
        &self.contract
    }

    /// The DDS QoS of `q`: reliable; latched is transient-local, depth 1; the others
    /// volatile, keep-last with the node's depth.
    fn qos(&self, q: TopicQos) -> QosProfile {
        let base = QosProfile::publisher_default().reliability_reliable(WhenFull::Wait(Duration::from_millis(500)));
        if q.latched {
            base.durability(Durability::TransientLocal).history(History::KeepLast { depth: 1 })
        } else {
            base.durability(Durability::Volatile).history(History::KeepLast { depth: self.depth })
        }
    }

    fn topic<M: RosMessage>(&self, topic: &str, q: TopicQos, reliability: Reliability) -> Result<(ros2_client::dds::rustdds::Topic, QosProfile)> {
        let topic = &self.resolve(topic);
        let name = Name::parse(topic).map_err(|e| anyhow::anyhow!("bad topic name {topic}: {e}"))?;
        let qos = match reliability {
            Reliability::Reliable => self.qos(q),
            Reliability::BestEffort => self.qos(q).reliability_best_effort(),
        };
        let t = self
            .node
            .create_topic(&name, MessageTypeName::new(M::PACKAGE, M::NAME), &qos)
            .map_err(|e| anyhow::anyhow!("cannot create topic {topic}: {e:?}"))?;
        Ok((t, qos))
    }

    /// A publisher on a contract topic, with the contract's name and QoS for it.
    pub fn publisher<M: RosMessage + Serialize>(&mut self, topic: Topic) -> Result<Publisher<M>> {
        let (name, q) = (self.contract.name(topic), self.contract.qos_of(topic));
        let (t, qos) = self.topic::<M>(&name, q, Reliability::Reliable)?;
        self.node.create_publisher(&t, Some(qos)).map_err(|e| anyhow::anyhow!("cannot publish on {name}: {e:?}"))
    }

    /// A subscription to a contract topic, with the contract's name and QoS for it.
    pub fn subscription<M: RosMessage + DeserializeOwned + 'static>(&mut self, topic: Topic) -> Result<Subscription<M>> {
        let (name, q) = (self.contract.name(topic), self.contract.qos_of(topic));
        self.subscription_named(&name, q)
    }

    /// A subscription to any topic by its resolved name (the recorder's extra topics).
    pub fn subscription_named<M: RosMessage + DeserializeOwned + 'static>(&mut self, topic: &str, q: TopicQos) -> Result<Subscription<M>> {
        self.subscription_with(topic, q, Reliability::Reliable)
    }

    /// A subscription to a contract topic with the contract's QoS but the given reliability.
    pub fn subscription_reliability<M: RosMessage + DeserializeOwned + 'static>(&mut self, topic: Topic, r: Reliability) -> Result<Subscription<M>> {
        let (name, q) = (self.contract.name(topic), self.contract.qos_of(topic));
        self.subscription_with(&name, q, r)
    }

    fn subscription_with<M: RosMessage + DeserializeOwned + 'static>(&mut self, topic: &str, q: TopicQos, r: Reliability) -> Result<Subscription<M>> {
        let (t, qos) = self.topic::<M>(topic, q, r)?;
        let topic = &self.resolve(topic);
        self.node.create_subscription(&t, Some(qos)).map_err(|e| anyhow::anyhow!("cannot subscribe to {topic}: {e:?}"))
    }

    /// What discovery knows of the publications on `topic` (a resolved ROS name): one entry
    /// per writer, with the QoS it announced.
    pub fn discovered_publications(&self, topic: &str) -> Vec<ros2_client::dds::rustdds::discovery::PublicationBuiltinTopicData> {
        let dds_name = format!("rt{}", self.resolve(topic));
        self._context.domain_participant().discovered_writers().into_iter().map(|w| w.publication_topic_data).filter(|p| p.topic_name == dds_name).collect()
    }

    /// Subscriptions matched with `publisher` (on `topic`). ros2-client logs an error
    /// when asked about an endpoint before its first match event; until discovery has
    /// seen a reader on the topic the answer is 0 anyway, so it is not asked then.
    pub fn matched_subscriptions<M: Serialize>(&self, topic: &str, publisher: &Publisher<M>) -> usize {
        if self.node.subscription_count(&self.resolve(topic)) == 0 {
            return 0;
        }
        publisher.get_subscription_count(&self.node)
    }

    /// Publishers matched with `subscription` (on `topic`); see [`Self::matched_subscriptions`].
    pub fn matched_publishers<M: DeserializeOwned + 'static>(&self, topic: &str, subscription: &Subscription<M>) -> usize {
        if self.node.publisher_count(&self.resolve(topic)) == 0 {
            return 0;
        }
        subscription.get_publisher_count(&self.node)
    }
}

/// The next message on `sub` that `parse` accepts, with its message info; a message it
/// refuses (bad JSON, an inconsistent task, ...) is logged and skipped, never fatal: input
/// from the network does not stop a node.
pub async fn next_valid<M, T, E>(
    sub: &Subscription<M>,
    topic: &str,
    parse: impl Fn(&M) -> std::result::Result<T, E>,
) -> Result<(T, M, ros2_client::MessageInfo)>
where
    M: DeserializeOwned + 'static,
    E: std::fmt::Display,
{
    loop {
        let (m, info) = sub.async_take().await.map_err(|e| anyhow::anyhow!("reading {topic}: {e:?}"))?;
        match parse(&m) {
            Ok(v) => return Ok((v, m, info)),
            Err(e) => tracing::warn!("{topic}: message ignored: {e}"),
        }
    }
}

/// Publishes, turning ros2-client's error into one that names the topic.
pub fn publish<M: Serialize + std::fmt::Debug>(publisher: &Publisher<M>, topic: &str, msg: M) -> Result<()> {
    publisher.publish(msg).map_err(|e| anyhow::anyhow!("publishing on {topic} failed: {e:?}"))
}

/// A flag set on SIGINT/SIGTERM, and a future that resolves when it is set.
#[derive(Clone)]
pub struct Shutdown(std::sync::Arc<std::sync::atomic::AtomicBool>);

impl Shutdown {
    pub fn install() -> Result<Self> {
        let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let f = flag.clone();
        ctrlc::set_handler(move || f.store(true, std::sync::atomic::Ordering::SeqCst)).context("cannot install the SIGINT/SIGTERM handler")?;
        Ok(Self(flag))
    }
    pub fn requested(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::SeqCst)
    }
    /// Resolves once shutdown is requested (polls every 50 ms).
    pub async fn wait(&self) {
        while !self.requested() {
            sleep(Duration::from_millis(50)).await;
        }
    }
}

/// Runs `fut` to completion on this thread, on a current-thread tokio runtime with its
/// timer (ros2-client's futures need no particular executor; the nodes' timers are
/// tokio's). Every node's async part goes through here.
pub fn block_on<F: std::future::Future>(fut: F) -> Result<F::Output> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_time().build().context("cannot start the tokio runtime")?;
    Ok(rt.block_on(fut))
}

/// A future that resolves after `d` (inside [`block_on`]).
pub async fn sleep(d: Duration) {
    tokio::time::sleep(d).await;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discovery_variables_map_onto_rustdds_or_are_refused() {
        let d = |r, p, l| Discovery::from_env_values(r, p, l);
        assert_eq!(d(None, None, None).unwrap(), Discovery::Subnet);
        assert_eq!(d(Some("SUBNET"), None, None).unwrap(), Discovery::Subnet);
        assert_eq!(d(Some("SYSTEM_DEFAULT"), Some(""), None).unwrap(), Discovery::Subnet);
        assert_eq!(d(Some("LOCALHOST"), None, None).unwrap(), Discovery::Localhost);
        assert_eq!(d(None, None, Some("1")).unwrap(), Discovery::Localhost, "the older ROS_LOCALHOST_ONLY=1");
        assert_eq!(d(Some("SUBNET"), None, Some("1")).unwrap(), Discovery::Subnet, "the range wins over ROS_LOCALHOST_ONLY");
        for (r, p, needle) in [(Some("OFF"), None, "OFF"), (Some("subnet"), None, "\"subnet\""), (None, Some("10.0.0.2"), "ROS_STATIC_PEERS")] {
            let e = d(r, p, None).unwrap_err().to_string();
            assert!(e.contains(needle) && e.contains("ROS_"), "{e}");
        }
    }
}
