//! Shared set-up of the agent's integration tests: the real embedder (needs
//! `scripts/setup.sh`; without it the tests fail naming that command).

use std::sync::{Arc, OnceLock};

use cgfm_embed::{EmbedderOptions, ModelPaths, TextEmbedder};

pub fn embedder() -> Arc<TextEmbedder> {
    static EMBEDDER: OnceLock<Arc<TextEmbedder>> = OnceLock::new();
    Arc::clone(EMBEDDER.get_or_init(|| {
        let paths = match ModelPaths::discover() {
            Ok(p) => p,
            Err(e) => panic!("agent tests need the text embedder: {e}"),
        };
        let options = EmbedderOptions {
            max_batch: 1,
            ..EmbedderOptions::default()
        };
        match TextEmbedder::new(&paths, options) {
            Ok(e) => Arc::new(e),
            Err(e) => panic!("agent tests need the text embedder: {e}"),
        }
    }))
}
