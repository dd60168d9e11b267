//! The crate's files through its public face: round trips, hostile bytes, and the third-party
//! Python `mcap` reader on what the writer wrote.

mod python_cross_check;
mod robustness;
mod roundtrip;
