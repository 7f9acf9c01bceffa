//! VLM replies: the HTTP body parser and every answer parser, typed errors only.
#![no_main]

use cgfm_reason::client::parse_response;
use cgfm_reason::parse::{parse_decision, parse_selection, parse_verification};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = parse_response(data);
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = parse_decision(text);
        let _ = parse_verification(text);
        let _ = parse_selection(text);
    }
});
