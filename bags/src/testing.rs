//! Synthetic runs for tests (placeholder).
