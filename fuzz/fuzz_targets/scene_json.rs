//! Scene files: a validated scene or a typed SceneError; an accepted scene re-reads.
#![no_main]

use cgfm_sim::scene::Scene;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data)
        && let Ok(scene) = Scene::from_json(text)
    {
        assert!(Scene::from_json(&scene.to_json()).is_ok());
    }
});
