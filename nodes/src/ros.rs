//! The one place that touches the ROS client: a node on `ros2-client` in the
//! domain given by `ROS_DOMAIN_ID`, its spinner thread, and publishers and
//! subscriptions of the run's contract topics, named and QoS'd by the contract
//! (`msgs/topics.toml`) from their [`Topic`] key.

use std::time::Duration;

use anyhow::{bail, Context as _, Result};
use macfn_msgs::{
    contract::{Contract, Topic, TopicQos},
    ros::RosMessage,
};
use ros2_client::{
    qos::{Durability, History, WhenFull},
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, QosProfile, Subscription,
};
use serde::{de::DeserializeOwned, Serialize};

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

/// A ROS 2 node with its spinner running on a background thread.
pub struct RosNode {
    pub node: Node,
    // Keeps the context alive for as long as the node.
    _context: Context,
    contract: Contract,
    /// Keep-last depth of the non-latched topics.
    depth: usize,
}

impl RosNode {
    /// Creates node `name` in the contract's namespace in the domain of `ROS_DOMAIN_ID`;
    /// `depth` overrides the contract's keep-last depth of the non-latched topics.
    pub fn new(contract: &Contract, name: &str, depth: Option<usize>) -> Result<Self> {
        Self::in_domain(domain_id_from_env()?, contract, name, depth)
    }

    /// Creates a node in an explicit ROS domain.
    pub fn in_domain(domain: u16, contract: &Contract, name: &str, depth: Option<usize>) -> Result<Self> {
        let namespace = contract.node_namespace();
        let context = Context::with_options(ContextOptions::new().domain_id(domain))
            .with_context(|| format!("cannot create a DDS participant in ROS domain {domain}"))?;
        let node_name = NodeName::new(namespace, name).map_err(|e| anyhow::anyhow!("bad node name {namespace}/{name}: {e}"))?;
        let mut node = context.new_node(node_name, NodeOptions::new().enable_rosout(true)).map_err(|e| anyhow::anyhow!("cannot create node {name}: {e:?}"))?;
        let spinner = node.spinner().map_err(|e| anyhow::anyhow!("cannot create spinner: {e:?}"))?;
        std::thread::Builder::new()
            .name("ros-spinner".into())
            .spawn(move || match block_on(spinner.spin()) {
                Ok(Ok(())) => {}
                Ok(Err(e)) => tracing::warn!("ROS spinner stopped: {e:?}"),
                Err(e) => tracing::warn!("ROS spinner did not start: {e:#}"),
            })
            .context("cannot start the spinner thread")?;
        tracing::debug!(domain, node = name, "ROS node up");
        Ok(Self { node, _context: context, depth: depth.unwrap_or(contract.qos.depth), contract: contract.clone() })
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

    fn topic<M: RosMessage>(&self, topic: &str, q: TopicQos) -> Result<(ros2_client::dds::rustdds::Topic, QosProfile)> {
        let name = Name::parse(topic).map_err(|e| anyhow::anyhow!("bad topic name {topic}: {e}"))?;
        let qos = self.qos(q);
        let t = self
            .node
            .create_topic(&name, MessageTypeName::new(M::PACKAGE, M::NAME), &qos)
            .map_err(|e| anyhow::anyhow!("cannot create topic {topic}: {e:?}"))?;
        Ok((t, qos))
    }

    /// A publisher on a contract topic, with the contract's name and QoS for it.
    pub fn publisher<M: RosMessage + Serialize>(&mut self, topic: Topic) -> Result<Publisher<M>> {
        let (name, q) = (self.contract.name(topic), self.contract.qos_of(topic));
        let (t, qos) = self.topic::<M>(&name, q)?;
        self.node.create_publisher(&t, Some(qos)).map_err(|e| anyhow::anyhow!("cannot publish on {name}: {e:?}"))
    }

    /// A subscription to a contract topic, with the contract's name and QoS for it.
    pub fn subscription<M: RosMessage + DeserializeOwned + 'static>(&mut self, topic: Topic) -> Result<Subscription<M>> {
        let (name, q) = (self.contract.name(topic), self.contract.qos_of(topic));
        self.subscription_named(&name, q)
    }

    /// A subscription to any topic by its resolved name (the recorder's extra topics).
    pub fn subscription_named<M: RosMessage + DeserializeOwned + 'static>(&mut self, topic: &str, q: TopicQos) -> Result<Subscription<M>> {
        let (t, qos) = self.topic::<M>(topic, q)?;
        self.node.create_subscription(&t, Some(qos)).map_err(|e| anyhow::anyhow!("cannot subscribe to {topic}: {e:?}"))
    }

    /// What discovery knows of the publications on `topic` (a resolved ROS name): one entry
    /// per writer, with the QoS it announced.
    pub fn discovered_publications(&self, topic: &str) -> Vec<ros2_client::dds::rustdds::discovery::PublicationBuiltinTopicData> {
        let dds_name = format!("rt{topic}");
        self._context.domain_participant().discovered_writers().into_iter().map(|w| w.publication_topic_data).filter(|p| p.topic_name == dds_name).collect()
    }

    /// Subscriptions matched with `publisher` (on `topic`). ros2-client logs an error
    /// when asked about an endpoint before its first match event; until discovery has
    /// seen a reader on the topic the answer is 0 anyway, so it is not asked then.
    pub fn matched_subscriptions<M: Serialize>(&self, topic: &str, publisher: &Publisher<M>) -> usize {
        if self.node.subscription_count(topic) == 0 {
            return 0;
        }
        publisher.get_subscription_count(&self.node)
    }

    /// Publishers matched with `subscription` (on `topic`); see [`Self::matched_subscriptions`].
    pub fn matched_publishers<M: DeserializeOwned + 'static>(&self, topic: &str, subscription: &Subscription<M>) -> usize {
        if self.node.publisher_count(topic) == 0 {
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
