//! Fuzzes the MCAP recording reader: any input must index to Ok or to an
//! error, never panic, and every frame it indexes must lie inside the input.
#![no_main]

use gaitrig::record::reader::{IndexOptions, index_bytes};
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    for opts in [
        IndexOptions::default(),
        IndexOptions {
            verify_crc: false,
            salvage: true,
        },
    ] {
        if let Ok(ix) = index_bytes(data, Path::new("fuzz.mcap"), opts) {
            for cam in &ix.cameras {
                for f in &cam.frames {
                    assert!(f.offset + f.len <= data.len());
                }
            }
            for m in &ix.messages {
                assert!(m.offset + m.len <= data.len());
            }
        }
    }
});
