//! The trigger box's line parser.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = gaitrig::sync::trigger::parse_device_line(&String::from_utf8_lossy(data));
});
