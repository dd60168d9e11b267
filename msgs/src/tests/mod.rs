//! The wire fixtures shared with Python (`msgs/tests/data`, also read by the bridge's pytest).

mod fixtures;
