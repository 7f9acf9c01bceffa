//! Graph files: any text gives a graph or a typed ConfigError, never a panic.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = cgfm_launch::GraphConfig::parse(text, Path::new("fuzz.toml"), Path::new("/"));
    }
});
