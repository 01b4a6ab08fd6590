//! The capture daemon's wiring: capture threads, taps and status.

pub mod logging;
pub mod notify;
pub mod rt;
pub mod signals;
pub mod tap;
