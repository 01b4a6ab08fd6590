//! Publishing over iceoryx2 shared memory: the frame header, service naming
//! and sizing, and the publishers of the capture threads.

pub mod header;
