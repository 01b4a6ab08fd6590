//! The keypoint CSV reader.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = gaitrig::csvfile::read_keypoint_rows(data);
});
