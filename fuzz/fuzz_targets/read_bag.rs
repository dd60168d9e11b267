//! Any byte sequence given to the bag reader and `bag info` yields a value or an error,
//! never a panic, an abort or an unbounded allocation.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz.mcap");
    let _ = macfn_bags::bag_info_bytes(path, data);
    let _ = macfn_bags::read_bag_bytes(path, data, &macfn_bags::ReadOptions::default());
    let _ = macfn_bags::read_messages_bytes(path, data);
});
