//! Episode files: validated episodes or a typed EpisodeError; accepted sets re-read.
#![no_main]

use cgfm_sim::episode::EpisodeSet;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data)
        && let Ok(set) = EpisodeSet::from_json(text)
    {
        assert!(EpisodeSet::from_json(&set.to_json()).is_ok());
    }
});
