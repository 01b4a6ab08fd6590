//! The control protocol: a request line parses (and then round-trips) or is refused.
#![no_main]
use gaitrig::control::{encode_request, parse_request, parse_response};
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let line = String::from_utf8_lossy(data);
    if let Ok(req) = parse_request(&line) {
        assert_eq!(parse_request(&encode_request(&req)).ok(), Some(req));
    }
    let _ = parse_response(&line);
});
