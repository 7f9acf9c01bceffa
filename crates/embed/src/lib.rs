//! Text embeddings for cgfm: the default feature extractor of the scene graph and of the
//! goal (docs/design.md, perception and embeddings). It runs all-MiniLM-L6-v2, converted to
//! ONNX by `scripts/export_minilm_onnx.py`, through ONNX Runtime loaded at run time from
//! the library of the PyPI `onnxruntime` wheel (`ort` with `load-dynamic`), tokenises with
//! the model's own `tokenizer.json`, mean-pools the last hidden state over real tokens and
//! L2-normalises, exactly as sentence-transformers does for this model.
//!
//! It must not download anything, guess at model files, or panic on a missing or broken
//! installation: every such case is an [`EmbedError`] that names the setup command
//! ([`SETUP_COMMAND`]). It knows nothing about scene graphs, goals or the simulator;
//! callers decide what text to embed.

mod embedder;
mod error;
mod paths;

pub use embedder::{CacheStats, EmbedderOptions, TextCache, TextEmbedder, runtime_environment};
pub use error::EmbedError;
pub use paths::{
    MODELS_DIR_ENV, ModelPaths, RUNTIME_LIBRARY_ENV, SETUP_COMMAND, default_models_dir,
};

/// Width of an all-MiniLM-L6-v2 sentence embedding.
pub const EMBEDDING_DIM: usize = 384;

/// Something that turns texts into features: the model itself ([`TextEmbedder`]), or a
/// client of a process that runs it (the process graph's `embed/text` service), so that
/// one process per graph holds the model. Every implementation returns, for a text, the
/// same vector [`TextEmbedder`] returns with `max_batch` 1.
pub trait Embed {
    /// Embeddings of many texts, in order, one row each.
    fn embed_batch(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, EmbedError>;

    /// The embedding of one text.
    fn embed(&self, text: &str) -> Result<Vec<f32>, EmbedError> {
        let mut rows = self.embed_batch(&[text])?;
        match (rows.pop(), rows.is_empty()) {
            (Some(row), true) => Ok(row),
            _ => Err(EmbedError::UnexpectedOutput {
                got: "not one row for one text".to_owned(),
                expected_dim: EMBEDDING_DIM,
            }),
        }
    }
}

impl<E: Embed + ?Sized> Embed for std::sync::Arc<E> {
    fn embed_batch(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, EmbedError> {
        E::embed_batch(self, texts)
    }

    fn embed(&self, text: &str) -> Result<Vec<f32>, EmbedError> {
        E::embed(self, text)
    }
}

impl Embed for TextEmbedder {
    fn embed_batch(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, EmbedError> {
        TextEmbedder::embed_batch(self, texts)
    }

    fn embed(&self, text: &str) -> Result<Vec<f32>, EmbedError> {
        TextEmbedder::embed(self, text)
    }
}

/// Cosine similarity of two feature vectors, in [-1, 1]; 0 when either is all zeros or
/// when their lengths differ (features of different extractors are not comparable).
pub fn cosine_similarity(a: &[f32], b: &[f32]) -> f32 {
    if a.len() != b.len() || a.is_empty() {
        return 0.0;
    }
    let (mut dot, mut norm_a, mut norm_b) = (0.0f64, 0.0f64, 0.0f64);
    for (&x, &y) in a.iter().zip(b) {
        dot += f64::from(x) * f64::from(y);
        norm_a += f64::from(x) * f64::from(x);
        norm_b += f64::from(y) * f64::from(y);
    }
    if norm_a <= 0.0 || norm_b <= 0.0 {
        return 0.0;
    }
    (dot / (norm_a.sqrt() * norm_b.sqrt())).clamp(-1.0, 1.0) as f32
}

/// Scales `v` to unit Euclidean length in place; leaves an all-zero vector unchanged.
pub fn l2_normalize(v: &mut [f32]) {
    let norm = v
        .iter()
        .map(|&x| f64::from(x) * f64::from(x))
        .sum::<f64>()
        .sqrt();
    if norm > 0.0 {
        for x in v {
            *x = (f64::from(*x) / norm) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_of_parallel_orthogonal_and_opposite_vectors() {
        assert!((cosine_similarity(&[1.0, 2.0], &[2.0, 4.0]) - 1.0).abs() < 1e-6);
        assert!(cosine_similarity(&[1.0, 0.0], &[0.0, 3.0]).abs() < 1e-6);
        assert!((cosine_similarity(&[1.0, 1.0], &[-1.0, -1.0]) + 1.0).abs() < 1e-6);
    }

    #[test]
    fn cosine_of_degenerate_inputs_is_zero() {
        assert_eq!(cosine_similarity(&[0.0, 0.0], &[1.0, 0.0]), 0.0);
        assert_eq!(cosine_similarity(&[1.0], &[1.0, 0.0]), 0.0);
        assert_eq!(cosine_similarity(&[], &[]), 0.0);
    }

    #[test]
    fn normalised_vector_has_unit_length() {
        let mut v = vec![3.0, 4.0];
        l2_normalize(&mut v);
        assert!((v[0] - 0.6).abs() < 1e-6 && (v[1] - 0.8).abs() < 1e-6);
        let mut zero = vec![0.0; 3];
        l2_normalize(&mut zero);
        assert_eq!(zero, vec![0.0; 3]);
    }
}
