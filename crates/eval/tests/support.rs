//! Shared set-up of the evaluation harness's integration tests: the real embedder (needs
//! `scripts/setup.sh`; without it the tests fail naming that command) and a small
//! procedural house with short episodes.

use std::sync::{Arc, OnceLock};

use cgfm_embed::{EmbedderOptions, ModelPaths, TextEmbedder};
use cgfm_sim::SimConfig;
use cgfm_sim::episode::{Episode, EpisodeConfig, generate_episodes};
use cgfm_sim::generate::{GeneratorConfig, generate_house};
use cgfm_sim::scene::Scene;

pub fn embedder() -> Arc<TextEmbedder> {
    static EMBEDDER: OnceLock<Arc<TextEmbedder>> = OnceLock::new();
    Arc::clone(EMBEDDER.get_or_init(|| {
        let paths = match ModelPaths::discover() {
            Ok(p) => p,
            Err(e) => panic!("eval tests need the text embedder: {e}"),
        };
        let options = EmbedderOptions {
            max_batch: 1,
            ..EmbedderOptions::default()
        };
        match TextEmbedder::new(&paths, options) {
            Ok(e) => Arc::new(e),
            Err(e) => panic!("eval tests need the text embedder: {e}"),
        }
    }))
}

// Not every test binary that includes this module uses it.
#[allow(dead_code)]
/// A small house and one episode with `subtasks` goals of at most `max_steps` actions.
pub fn house_and_episode(seed: u64, subtasks: usize, max_steps: u32) -> (Scene, Episode) {
    let scene = generate_house(&GeneratorConfig {
        seed,
        target_objects: Some(50),
        ..Default::default()
    });
    let config = EpisodeConfig {
        seed,
        subtasks: (subtasks, subtasks),
        max_steps_per_subtask: max_steps,
        ..EpisodeConfig::default()
    };
    let mut episodes = match generate_episodes(&scene, 1, &config) {
        Ok(e) => e,
        Err(e) => panic!("episode generation failed: {e}"),
    };
    let episode = episodes.remove(0);
    (scene, episode)
}

/// A quarter-size camera (160 × 120) keeps the loop tests to seconds.
#[allow(dead_code)]
pub fn small_sim_config() -> SimConfig {
    let mut config = SimConfig::default();
    config.camera.width = 160;
    config.camera.height = 120;
    config.detector.min_mask_px = 10;
    config
}
