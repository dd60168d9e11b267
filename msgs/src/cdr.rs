//! CDR with the 4-byte encapsulation header (`00 01 00 00` little endian), the
//! form in which DDS sends and rosbag2 stores ROS 2 messages.

use byteorder::{BigEndian, LittleEndian};

use crate::error::{Error, Result};
use crate::ros::RosMessage;

const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Serialises `msg` as little-endian CDR with its encapsulation header.
pub fn encode<M: RosMessage>(msg: &M) -> Vec<u8> {
    let mut out = CDR_LE.to_vec();
    // Serialising these plain structs into a Vec cannot fail.
    cdr_encoding::to_writer::<_, LittleEndian, _>(&mut out, msg).expect("CDR serialisation into a Vec");
    out
}

/// Decodes a CDR payload with its encapsulation header; never panics on any input.
pub fn decode<M: RosMessage>(bytes: &[u8]) -> Result<M> {
    if bytes.len() < 4 {
        return Err(Error::ShortPayload { len: bytes.len() });
    }
    let body = &bytes[4..];
    let res = match [bytes[0], bytes[1]] {
        [0x00, 0x01] => cdr_encoding::from_bytes::<M, LittleEndian>(body),
        [0x00, 0x00] => cdr_encoding::from_bytes::<M, BigEndian>(body),
        other => return Err(Error::Encapsulation(other)),
    };
    res.map(|(m, _)| m).map_err(|e| Error::Cdr { type_name: M::NAME, detail: e.to_string() })
}
