//! rosbag2 MCAP bags (placeholder, being written).
