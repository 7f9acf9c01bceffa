//! [`TextEmbedder`]: tokenizer + ONNX session + pooling, with a small cache by text.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError, TryLockError};

use ort::environment::Environment;
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::Tensor;
use tokenizers::{Tokenizer, TruncationParams};

use crate::error::EmbedError;
use crate::paths::ModelPaths;
use crate::{EMBEDDING_DIM, l2_normalize};

const OUTPUT_NAME: &str = "last_hidden_state";

/// Tuning knobs; the defaults suit the evaluation loop on a small CPU.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EmbedderOptions {
    /// ONNX Runtime intra-op threads. One keeps results bit-identical across runs and
    /// leaves the other core to the caller.
    pub intra_threads: usize,
    /// Longest input in tokens, [CLS] and [SEP] included (the model was trained on 128
    /// and accepts at most 512); longer texts are truncated.
    pub max_tokens: usize,
    /// Texts per ONNX Runtime call in [`TextEmbedder::embed_batch`].
    pub max_batch: usize,
    /// Cached embeddings kept; when it is full the oldest entry makes room (about
    /// 1.7 kB each: 384 f32 and the text). 0 disables it.
    pub cache_capacity: usize,
    /// ONNX Runtime sessions: threads sharing the embedder (and its cache) run the model
    /// at the same time on different sessions, each costing one copy of the model.
    pub sessions: usize,
}

impl Default for EmbedderOptions {
    fn default() -> Self {
        Self {
            intra_threads: 1,
            max_tokens: 128,
            max_batch: 64,
            // A house's detection, context and goal texts (a few hundred) fit; ≈ 1.7 MB.
            cache_capacity: 1024,
            sessions: 1,
        }
    }
}

/// Hits and misses of the embedding cache since the embedder was built.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CacheStats {
    pub hits: u64,
    pub misses: u64,
    pub entries: usize,
}

/// all-MiniLM-L6-v2 sentence embeddings (384-D, L2-normalised). Safe to share between
/// threads; calls into ONNX Runtime run on a free session of
/// [`EmbedderOptions::sessions`] and wait when every one is busy.
pub struct TextEmbedder {
    sessions: Vec<Mutex<Session>>,
    tokenizer: Tokenizer,
    options: EmbedderOptions,
    cache: TextCache,
    paths: ModelPaths,
}

/// Embeddings by exact text, the oldest evicted first: the cache of [`TextEmbedder`] and
/// of any other [`crate::Embed`] that is costly per call (e.g. one across processes).
/// Thread-safe; the texts of a batch that are not cached go to `raw` together.
pub struct TextCache {
    capacity: usize,
    inner: Mutex<Cache>,
}

#[derive(Default)]
struct Cache {
    by_text: HashMap<String, Arc<[f32]>>,
    /// Insertion order, for evicting the oldest.
    order: VecDeque<String>,
    stats: CacheStats,
}

impl Cache {
    /// Inserts `text`, evicting the oldest entries beyond `capacity`.
    fn insert(&mut self, text: &str, embedding: Arc<[f32]>, capacity: usize) {
        if self.by_text.insert(text.to_owned(), embedding).is_none() {
            self.order.push_back(text.to_owned());
        }
        while self.by_text.len() > capacity {
            let Some(oldest) = self.order.pop_front() else {
                break;
            };
            self.by_text.remove(&oldest);
        }
    }
}

impl TextCache {
    /// A cache of at most `capacity` embeddings; 0 caches nothing.
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity,
            inner: Mutex::new(Cache::default()),
        }
    }

    pub fn stats(&self) -> CacheStats {
        let cache = self.lock();
        CacheStats {
            entries: cache.by_text.len(),
            ..cache.stats
        }
    }

    fn lock(&self) -> MutexGuard<'_, Cache> {
        self.inner.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Embeddings of `texts`, in order: cached ones from the cache, the others (each once)
    /// from one call of `raw`, which must return one row per text it is given.
    pub fn embed_through(
        &self,
        texts: &[&str],
        mut raw: impl FnMut(&[&str]) -> Result<Vec<Vec<f32>>, EmbedError>,
    ) -> Result<Vec<Vec<f32>>, EmbedError> {
        if self.capacity == 0 {
            return checked_rows(texts.len(), raw(texts)?);
        }
        let mut missing: Vec<&str> = Vec::new();
        {
            let mut cache = self.lock();
            for &text in texts {
                if cache.by_text.contains_key(text) {
                    cache.stats.hits += 1;
                } else if !missing.contains(&text) {
                    cache.stats.misses += 1;
                    missing.push(text);
                }
            }
        }
        let fresh = if missing.is_empty() {
            Vec::new()
        } else {
            checked_rows(missing.len(), raw(&missing)?)?
        };
        let mut cache = self.lock();
        let mut fresh_by_text: HashMap<&str, Arc<[f32]>> = HashMap::with_capacity(fresh.len());
        for (&text, embedding) in missing.iter().zip(fresh) {
            fresh_by_text.insert(text, Arc::from(embedding));
        }
        let mut out = Vec::with_capacity(texts.len());
        for &text in texts {
            let embedding = match fresh_by_text.get(text) {
                Some(e) => Arc::clone(e),
                None => match cache.by_text.get(text) {
                    Some(e) => Arc::clone(e),
                    // Evicted between the two locks by another thread: embed it again.
                    None => Arc::from(checked_rows(1, raw(&[text])?)?.remove(0)),
                },
            };
            out.push(embedding.to_vec());
        }
        // In the order the texts came, so that eviction does not depend on hashing.
        for text in missing {
            if let Some(embedding) = fresh_by_text.remove(text) {
                cache.insert(text, embedding, self.capacity);
            }
        }
        Ok(out)
    }
}

/// `rows` when it has `expected` rows, else the error that says so.
fn checked_rows(expected: usize, rows: Vec<Vec<f32>>) -> Result<Vec<Vec<f32>>, EmbedError> {
    if rows.len() == expected {
        Ok(rows)
    } else {
        Err(EmbedError::UnexpectedOutput {
            got: format!("{} rows for {expected} texts", rows.len()),
            expected_dim: EMBEDDING_DIM,
        })
    }
}

/// ONNX Runtime allows one environment per process; every embedder shares it.
static ENVIRONMENT: Mutex<Option<(Environment, PathBuf)>> = Mutex::new(None);

/// The process's ONNX Runtime environment, loading `library` on first use. Shared with
/// every other ONNX user in the process (e.g. cgfm-perception); a later call with another
/// library path gets the already loaded one (with a warning).
pub fn runtime_environment(library: &Path) -> Result<Environment, EmbedError> {
    let mut slot = ENVIRONMENT.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some((environment, loaded_from)) = slot.as_ref() {
        if loaded_from != library {
            tracing::warn!(
                requested = %library.display(),
                loaded = %loaded_from.display(),
                "ONNX Runtime is already loaded in this process; using the loaded library"
            );
        }
        return Ok(environment.clone());
    }
    let builder = ort::init_from(library).map_err(|e| EmbedError::RuntimeLibrary {
        path: library.to_path_buf(),
        reason: e.to_string(),
    })?;
    let environment = builder
        .with_name("cgfm")
        .build()
        .map_err(|e| EmbedError::Runtime {
            action: "create its environment",
            reason: e.to_string(),
        })?;
    *slot = Some((environment.clone(), library.to_path_buf()));
    Ok(environment)
}

fn runtime_error<E: std::fmt::Display>(action: &'static str) -> impl FnOnce(E) -> EmbedError {
    move |e| EmbedError::Runtime {
        action,
        reason: e.to_string(),
    }
}

impl TextEmbedder {
    /// Finds the files ([`ModelPaths::discover`]) and loads them with default options.
    pub fn discover() -> Result<Self, EmbedError> {
        Self::new(&ModelPaths::discover()?, EmbedderOptions::default())
    }

    /// Loads the runtime library (once per process), the ONNX model and the tokenizer.
    pub fn new(paths: &ModelPaths, options: EmbedderOptions) -> Result<Self, EmbedError> {
        paths.check_present()?;
        let environment = runtime_environment(&paths.runtime_library)?;
        let sessions = (0..options.sessions.max(1))
            .map(|_| Self::session(&environment, paths, &options).map(Mutex::new))
            .collect::<Result<Vec<_>, _>>()?;
        let first = sessions[0].lock().unwrap_or_else(PoisonError::into_inner);
        if !first.outputs().iter().any(|o| o.name() == OUTPUT_NAME) {
            return Err(EmbedError::UnexpectedOutput {
                got: format!(
                    "outputs {:?}",
                    first
                        .outputs()
                        .iter()
                        .map(|o| o.name().to_owned())
                        .collect::<Vec<_>>()
                ),
                expected_dim: EMBEDDING_DIM,
            });
        }
        drop(first);

        let tokenizer_error = |reason: String| EmbedError::TokenizerLoad {
            path: paths.tokenizer.clone(),
            reason,
        };
        let mut tokenizer =
            Tokenizer::from_file(&paths.tokenizer).map_err(|e| tokenizer_error(e.to_string()))?;
        // The file pads every input to 128 tokens; pad per batch instead (module docs).
        tokenizer.with_padding(None);
        tokenizer
            .with_truncation(Some(TruncationParams {
                max_length: options.max_tokens.clamp(8, 512),
                ..TruncationParams::default()
            }))
            .map_err(|e| tokenizer_error(e.to_string()))?;

        Ok(Self {
            sessions,
            tokenizer,
            cache: TextCache::new(options.cache_capacity),
            options,
            paths: paths.clone(),
        })
    }

    fn session(
        environment: &Environment,
        paths: &ModelPaths,
        options: &EmbedderOptions,
    ) -> Result<Session, EmbedError> {
        Session::builder(environment)
            .map_err(runtime_error("create a session builder"))?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(runtime_error("set the optimisation level"))?
            .with_intra_threads(options.intra_threads.max(1))
            .map_err(runtime_error("set its thread count"))?
            .commit_from_file(&paths.model)
            .map_err(|e| EmbedError::Runtime {
                action: "load the model",
                reason: format!("{}: {e}", paths.model.display()),
            })
    }

    /// A session no other thread is running, else the first one once it is free.
    fn free_session(&self) -> MutexGuard<'_, Session> {
        for session in &self.sessions {
            match session.try_lock() {
                Ok(guard) => return guard,
                Err(TryLockError::Poisoned(poisoned)) => return poisoned.into_inner(),
                Err(TryLockError::WouldBlock) => {}
            }
        }
        self.sessions[0]
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
    }

    /// Length of every embedding this embedder returns.
    pub fn dimension(&self) -> usize {
        EMBEDDING_DIM
    }

    /// Where the model, tokenizer and runtime library were loaded from.
    pub fn paths(&self) -> &ModelPaths {
        &self.paths
    }

    pub fn cache_stats(&self) -> CacheStats {
        self.cache.stats()
    }

    /// The embedding of one text, from the cache when it was embedded before.
    pub fn embed(&self, text: &str) -> Result<Vec<f32>, EmbedError> {
        let mut out = self.embed_batch(&[text])?;
        out.pop().ok_or_else(|| EmbedError::UnexpectedOutput {
            got: "no rows".to_owned(),
            expected_dim: EMBEDDING_DIM,
        })
    }

    /// Embeddings of many texts, in order. Texts not in the cache are embedded together
    /// (padded to the longest of each chunk of `max_batch`).
    pub fn embed_batch(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, EmbedError> {
        self.cache
            .embed_through(texts, |missing| self.embed_batch_uncached(missing))
    }

    /// Embeddings of many texts without consulting or filling the cache.
    pub fn embed_batch_uncached(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, EmbedError> {
        let mut out = Vec::with_capacity(texts.len());
        for chunk in texts.chunks(self.options.max_batch.max(1)) {
            out.extend(self.run_model(chunk)?);
        }
        Ok(out)
    }

    fn run_model(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, EmbedError> {
        if texts.is_empty() {
            return Ok(Vec::new());
        }
        let mut encodings = Vec::with_capacity(texts.len());
        for &text in texts {
            let encoding = self
                .tokenizer
                .encode(text, true)
                .map_err(|e| EmbedError::Tokenize {
                    text: text.to_owned(),
                    reason: e.to_string(),
                })?;
            encodings.push(encoding);
        }
        let batch = encodings.len();
        let sequence = encodings
            .iter()
            .map(|e| e.get_ids().len())
            .max()
            .unwrap_or(0)
            .max(1);
        let mut input_ids = vec![0i64; batch * sequence];
        let mut attention_mask = vec![0i64; batch * sequence];
        for (row, encoding) in encodings.iter().enumerate() {
            let base = row * sequence;
            for (col, (&id, &mask)) in encoding
                .get_ids()
                .iter()
                .zip(encoding.get_attention_mask())
                .enumerate()
            {
                input_ids[base + col] = i64::from(id);
                attention_mask[base + col] = i64::from(mask);
            }
        }
        let shape = [batch as i64, sequence as i64];
        let ids_tensor =
            Tensor::from_array((shape, input_ids)).map_err(runtime_error("build input_ids"))?;
        let mask_tensor = Tensor::from_array((shape, attention_mask.clone()))
            .map_err(runtime_error("build attention_mask"))?;

        let mut session = self.free_session();
        let outputs = session
            .run(ort::inputs![
                "input_ids" => ids_tensor,
                "attention_mask" => mask_tensor,
            ])
            .map_err(runtime_error("run the model"))?;
        let value = outputs
            .get(OUTPUT_NAME)
            .ok_or_else(|| EmbedError::UnexpectedOutput {
                got: "no last_hidden_state".to_owned(),
                expected_dim: EMBEDDING_DIM,
            })?;
        let (out_shape, hidden) = value
            .try_extract_tensor::<f32>()
            .map_err(runtime_error("read last_hidden_state"))?;
        let dims: Vec<i64> = out_shape.iter().copied().collect();
        if dims != [batch as i64, sequence as i64, EMBEDDING_DIM as i64] {
            return Err(EmbedError::UnexpectedOutput {
                got: format!("{dims:?}"),
                expected_dim: EMBEDDING_DIM,
            });
        }
        Ok(mean_pool(hidden, &attention_mask, batch, sequence))
    }
}

/// sentence-transformers' Pooling(mean) + Normalize: average of the token states where
/// the mask is 1, then unit length.
fn mean_pool(hidden: &[f32], mask: &[i64], batch: usize, sequence: usize) -> Vec<Vec<f32>> {
    let mut out = Vec::with_capacity(batch);
    for row in 0..batch {
        let mut sum = vec![0.0f64; EMBEDDING_DIM];
        let mut count = 0usize;
        for col in 0..sequence {
            if mask[row * sequence + col] == 0 {
                continue;
            }
            count += 1;
            let start = (row * sequence + col) * EMBEDDING_DIM;
            for (acc, &x) in sum.iter_mut().zip(&hidden[start..start + EMBEDDING_DIM]) {
                *acc += f64::from(x);
            }
        }
        let denominator = count.max(1) as f64;
        let mut pooled: Vec<f32> = sum.iter().map(|&s| (s / denominator) as f32).collect();
        l2_normalize(&mut pooled);
        out.push(pooled);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_cache_evicts_its_oldest_entry_only() {
        let mut cache = Cache::default();
        let e = |v: f32| -> Arc<[f32]> { Arc::from(vec![v]) };
        for (i, text) in ["a", "b", "c"].iter().enumerate() {
            cache.insert(text, e(i as f32), 2);
        }
        assert_eq!(cache.by_text.len(), 2);
        assert!(!cache.by_text.contains_key("a"), "the oldest goes");
        assert!(cache.by_text.contains_key("b") && cache.by_text.contains_key("c"));
        // Inserting a text again keeps one entry (and one place in the order).
        cache.insert("c", e(9.0), 2);
        cache.insert("d", e(3.0), 2);
        assert_eq!(cache.order, ["c", "d"]);
        assert_eq!(cache.by_text["c"].as_ref(), [9.0]);
    }

    #[test]
    fn the_cache_asks_for_each_missing_text_once_and_keeps_the_order() {
        let cache = TextCache::new(8);
        let mut asked: Vec<Vec<String>> = Vec::new();
        let mut raw = |texts: &[&str]| -> Result<Vec<Vec<f32>>, EmbedError> {
            asked.push(texts.iter().map(|t| (*t).to_owned()).collect());
            Ok(texts.iter().map(|t| vec![t.len() as f32]).collect())
        };
        let rows = cache
            .embed_through(&["mug", "sofa", "mug"], &mut raw)
            .unwrap();
        assert_eq!(rows, [vec![3.0], vec![4.0], vec![3.0]]);
        let rows = cache.embed_through(&["sofa", "lamp"], &mut raw).unwrap();
        assert_eq!(rows, [vec![4.0], vec![4.0]]);
        assert_eq!(asked, [vec!["mug", "sofa"], vec!["lamp"]]);
        let stats = cache.stats();
        assert_eq!((stats.hits, stats.misses, stats.entries), (1, 3, 3));
    }

    #[test]
    fn a_source_that_returns_too_few_rows_is_an_error_not_a_short_answer() {
        let cache = TextCache::new(8);
        let error = cache
            .embed_through(&["mug", "sofa"], |_| Ok(vec![vec![1.0]]))
            .unwrap_err();
        assert!(error.to_string().contains("1 rows for 2 texts"), "{error}");
        let uncached = TextCache::new(0);
        assert!(
            uncached
                .embed_through(&["mug"], |_| Ok(Vec::new()))
                .is_err()
        );
        assert_eq!(cache.stats().entries, 0, "nothing half-cached");
    }

    #[test]
    fn mean_pool_ignores_padding() {
        // batch 1, sequence 2: token 0 real (all 1.0), token 1 padding (all 9.0)
        let mut hidden = vec![1.0f32; EMBEDDING_DIM];
        hidden.extend(vec![9.0f32; EMBEDDING_DIM]);
        let pooled = mean_pool(&hidden, &[1, 0], 1, 2);
        let expected = 1.0 / (EMBEDDING_DIM as f32).sqrt();
        assert!(pooled[0].iter().all(|&x| (x - expected).abs() < 1e-6));
    }
}
