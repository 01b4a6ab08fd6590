//! The rig configuration loader.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = gaitrig::config::parse(&String::from_utf8_lossy(data), std::path::Path::new("rig.toml"));
});
