//! MACFN flow mathematics (placeholder, being written).
