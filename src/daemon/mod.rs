//! The capture daemon's wiring: capture threads, taps and status.

pub mod tap;
