//! What a finished bag file holds, as its writer counted it: read by the rosbag2 metadata
//! ([`crate::metadata`]) and returned by the writer ([`crate::writer`]).

use std::path::PathBuf;

use crate::qos::QosProfileInfo;

/// One channel of a finished bag.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelSummary {
    pub topic: String,
    pub type_name: String,
    pub count: u64,
    /// The offered QoS profiles written with the channel.
    pub qos: Vec<QosProfileInfo>,
    /// `RIHS01_...`, empty if unknown.
    pub type_hash: String,
}

/// What a finished bag holds.
#[derive(Clone, Debug, PartialEq)]
pub struct BagSummary {
    pub path: PathBuf,
    pub message_count: u64,
    /// In channel order.
    pub channels: Vec<ChannelSummary>,
    /// First and last log time (ns), if any message was written.
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
}
