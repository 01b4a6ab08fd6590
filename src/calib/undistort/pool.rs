//! Worker pool (filled in below).
