//! rosbag2-layout MCAP bags of macfn runs, with no ROS runtime inside.
//!
//! - [`writer`]: [`BagWriter`] writes CDR messages the recorder node received into a chunked,
//!   zstd-compressed MCAP with the `ros2` profile, the channel metadata rosbag2 (Jazzy) writes,
//!   and the `rosbag2` metadata record at close (the bare BagMetadata node, [`metadata`]).
//! - [`metadata`]: rosbag2's BagMetadata: the YAML of the MCAP record and of a bag directory's
//!   `metadata.yaml`, a decoder that follows `rosbag2_storage/yaml.hpp`, and [`bag_files`]
//!   (a directory's storage files). [`qos`]: the offered QoS profiles rosbag2 stores.
//! - [`reader`]: [`read_dataset`] turns one or many bags into complete episodes
//!   (states, observations, actions, rewards matched by sim-time stamp), see [`episodes`].
//! - [`info`]: [`bag_info`] summarises one bag (topics, counts, episodes, closed or not).
//! - [`read_messages`]: every message of a bag as stored (topic, times, CDR bytes), for round-trip checks.
//!
//! A bag is a file, or a rosbag2 directory (`metadata.yaml` and the files it lists), as the
//! recorder writes it ([`record`]); [`read_dataset`] and [`bag_info`] take either.
//!
//! A file the recorder never closed (no summary) is read linearly up to its last complete
//! chunk; anything that is not a ros2 MCAP gives an [`Error`] naming the file.

//! ```
//! use macfn_bags::{read_dataset, testing::{SyntheticEpisode, SyntheticRun}};
//!
//! let dir = std::env::temp_dir().join(format!("macfn-bags-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir).unwrap();
//! let path = dir.join("run_000.mcap");
//! // Two agents, three episodes of 5 steps, written as the recorder writes a run.
//! let written = SyntheticRun::new(2, vec![SyntheticEpisode::complete(5); 3]).write(&path).unwrap();
//! // The bag back as episodes: states, observations, actions and rewards matched by stamp.
//! let data = read_dataset(&[path]).unwrap();
//! assert_eq!(data.task.n_agents, 2);
//! assert_eq!(data.episodes, written);
//! let e = &data.episodes[0];
//! assert_eq!((e.states.len(), e.actions[1].len(), e.rewards.len()), (6, 5, 5));
//! # std::fs::remove_dir_all(&dir).ok();
//! ```

pub mod episodes;
pub mod error;
pub mod info;
pub mod metadata;
pub mod qos;
pub mod reader;
pub mod record;
mod scan;
pub mod summary;
pub mod testing;
pub mod writer;

pub use episodes::{Assembled, Assembler, Episode};
pub use error::{Error, Result};
pub use info::{bag_info, bag_info_bytes, bag_info_with, BagInfo, TopicInfo};
pub use metadata::{bag_files, BagMetadata};
pub use qos::{Durability, History, Liveliness, QosProfileInfo, Reliability, RmwTime};
pub use reader::{read_bag_bytes, read_dataset, read_dataset_with, Dataset, ReadOptions};
pub use scan::{read_messages, read_messages_bytes, MessageLog, RawMessage};
pub use writer::{BagSummary, BagWriter, ChannelSummary, Compression, WriterOptions};

#[cfg(test)]
mod tests;
