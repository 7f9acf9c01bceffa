//! The embedder through the real ONNX Runtime and the converted all-MiniLM-L6-v2.
//! These need `scripts/setup.sh` (CI runs it first); without the model they fail with
//! the setup command in the message instead of skipping.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::path::Path;
use std::sync::OnceLock;

use cgfm_embed::{
    EMBEDDING_DIM, EmbedError, EmbedderOptions, ModelPaths, SETUP_COMMAND, TextEmbedder,
    cosine_similarity,
};

fn embedder() -> &'static TextEmbedder {
    static EMBEDDER: OnceLock<TextEmbedder> = OnceLock::new();
    EMBEDDER.get_or_init(|| match TextEmbedder::discover() {
        Ok(embedder) => embedder,
        Err(error) => panic!("the embedder tests need the model: {error}"),
    })
}

fn sim(a: &str, b: &str) -> f32 {
    let e = embedder();
    let (x, y) = (e.embed(a).expect("embed a"), e.embed(b).expect("embed b"));
    cosine_similarity(&x, &y)
}

#[test]
fn embeddings_are_unit_length_and_384_wide() {
    let v = embedder().embed("a red mug on the counter").expect("embed");
    assert_eq!(v.len(), EMBEDDING_DIM);
    let norm: f32 = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-4, "norm {norm}");
}

#[test]
fn similar_sentences_score_above_dissimilar_ones() {
    let mug_cup = sim("a red mug on the counter", "a coffee cup");
    let mug_bathtub = sim("a red mug on the counter", "a bathtub");
    assert!(
        mug_cup > mug_bathtub + 0.1,
        "cup {mug_cup} vs bathtub {mug_bathtub}"
    );

    let sofa = sim("a comfortable sofa in the living room", "a couch to sit on");
    let sofa_fridge = sim("a comfortable sofa in the living room", "a refrigerator");
    assert!(
        sofa > sofa_fridge + 0.1,
        "couch {sofa} vs fridge {sofa_fridge}"
    );
}

#[test]
fn category_words_rank_by_meaning() {
    assert!(sim("mug", "cup") > sim("mug", "bed"));
    assert!(sim("toilet", "bathroom") > sim("toilet", "bookshelf"));
    assert!(sim("bed", "pillow") > sim("bed", "oven"));
}

#[test]
fn batch_equals_single_despite_padding() {
    let e = embedder();
    let texts = [
        "mug",
        "a large wooden dining table next to the window in the kitchen",
        "tv",
    ];
    let batch = e.embed_batch_uncached(&texts).expect("batch");
    for (text, batched) in texts.iter().zip(&batch) {
        let single = e.embed_batch_uncached(&[text]).expect("single").remove(0);
        let max_diff = single
            .iter()
            .zip(batched)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            max_diff < 1e-5,
            "{text}: batch vs single differ by {max_diff}"
        );
    }
}

#[test]
fn embedding_is_deterministic_and_cache_returns_the_same_vector() {
    let e = embedder();
    let first = e.embed_batch_uncached(&["a potted plant"]).expect("first");
    let second = e.embed_batch_uncached(&["a potted plant"]).expect("second");
    assert_eq!(first, second);
    let before = e.cache_stats();
    let cached_a = e.embed("a green potted plant").expect("cached a");
    let cached_b = e.embed("a green potted plant").expect("cached b");
    assert_eq!(cached_a, cached_b);
    let after = e.cache_stats();
    assert!(after.hits > before.hits, "{before:?} -> {after:?}");
    assert_eq!(
        cached_a,
        e.embed_batch_uncached(&["a green potted plant"])
            .expect("uncached")[0]
    );
}

#[test]
fn empty_text_and_empty_batch_do_not_fail() {
    let e = embedder();
    assert!(e.embed_batch(&[]).expect("empty batch").is_empty());
    assert_eq!(e.embed("").expect("empty text").len(), EMBEDDING_DIM);
}

#[test]
fn missing_model_names_the_setup_command() {
    let paths = ModelPaths::discover().expect("models dir");
    let broken = ModelPaths {
        model: Path::new("/nonexistent/minilm/model.onnx").to_path_buf(),
        ..paths
    };
    let error = TextEmbedder::new(&broken, EmbedderOptions::default())
        .err()
        .expect("a missing model must fail");
    assert!(matches!(error, EmbedError::FileMissing { .. }), "{error:?}");
    let message = error.to_string();
    assert!(message.contains(SETUP_COMMAND), "{message}");
    assert!(
        message.contains("/nonexistent/minilm/model.onnx"),
        "{message}"
    );
}

#[test]
fn missing_runtime_library_names_the_setup_command() {
    let paths = ModelPaths::discover().expect("models dir");
    let broken = ModelPaths {
        runtime_library: Path::new("/nonexistent/lib/libonnxruntime.so").to_path_buf(),
        ..paths
    };
    let message = TextEmbedder::new(&broken, EmbedderOptions::default())
        .err()
        .expect("a missing library must fail")
        .to_string();
    assert!(message.contains(SETUP_COMMAND), "{message}");
    assert!(message.contains("ORT_DYLIB_PATH"), "{message}");
}
