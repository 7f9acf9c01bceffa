//! The `embed/text` service (docs/process-graph.md): one stage of a graph holds the text
//! model and answers ([`answer_embed_request`]); the others embed through a
//! [`RemoteEmbedder`], which asks it and caches what it got. A text gets the same vector
//! either way, so a stage's results do not depend on which process ran the model.

use std::time::{Duration, Instant};

use cgfm_bus::{Bus, RequestClient};
use cgfm_embed::{EMBEDDING_DIM, Embed, EmbedError, TextCache};
use cgfm_wire::embed::{EMBED_SERVICE, EmbedReply, EmbedRequest};
use cgfm_wire::{decode, encode};

use crate::StageError;

/// How long one request may take: a chunk of [`TEXTS_PER_REQUEST`] new texts embedded one
/// at a time is a few tens of milliseconds.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(2);
/// New texts per request.
const TEXTS_PER_REQUEST: usize = 32;
/// Pause between tries while no server answers (none running, or it is restarting).
const RETRY_PAUSE: Duration = Duration::from_millis(50);
/// Waiting this long for a server is normal (its stage starting); longer is logged.
const QUIET_WAIT: Duration = Duration::from_secs(1);
/// Embeddings a client keeps (≈ 1.7 kB each): a few episodes' goal, context and attribute
/// texts (a 3-subtask episode asked for about 90). Small, because the stage asking is small:
/// a full cache of 2 048 (3.5 MB) would be an eighth of reasoning's memory.
pub const CLIENT_CACHE_ENTRIES: usize = 256;
/// How long a client keeps asking before the embedding fails: enough for the server's
/// stage to be respawned and load its model, shorter than a stage's health timeout.
pub const DEFAULT_PATIENCE: Duration = Duration::from_secs(10);

/// What one served request did.
#[derive(Debug)]
pub struct Answered {
    /// The enveloped [`EmbedReply`].
    pub reply: Vec<u8>,
    /// Texts embedded (0 when the request was refused).
    pub texts: usize,
}

/// Answers one `embed/text` request with `embedder`. A request that does not decode is
/// [`StageError::BadInput`] (declined); one that is too large, or that the model fails
/// on, gets an [`EmbedReply::Failed`] that says why, so the client fails at once.
pub fn answer_embed_request(embedder: &dyn Embed, request: &[u8]) -> Result<Answered, StageError> {
    let request =
        decode::<EmbedRequest>(request).map_err(|e| StageError::bad_input(EMBED_SERVICE, e))?;
    let (reply, texts) = match request.refusal() {
        Some(why) => {
            tracing::warn!(
                requester = request.requester_pid,
                "refusing an embedding request: {why}"
            );
            (EmbedReply::Failed(format!("request refused: {why}")), 0)
        }
        None => {
            let texts: Vec<&str> = request.texts.iter().map(String::as_str).collect();
            match embedder.embed_batch(&texts) {
                Ok(rows) => (EmbedReply::Embeddings(rows), texts.len()),
                Err(error) => (EmbedReply::Failed(error.to_string()), 0),
            }
        }
    };
    let reply = encode(&reply).map_err(|e| StageError::Failed {
        stage: String::new(),
        reason: format!("encoding an embedding reply: {e}"),
    })?;
    Ok(Answered { reply, texts })
}

/// An [`Embed`] that asks the graph's `embed/text` service, with a cache by text. It
/// has its own bus node (`<stage>-embed`), so it can be called from deep inside a stage's
/// `handle` without the stage's outbox. A call blocks until the answer comes: while no
/// server answers it retries for its patience, then fails with an error that names the
/// service.
pub struct RemoteEmbedder {
    // Declared before the node so that it is dropped first.
    client: RequestClient,
    _bus: Bus,
    cache: TextCache,
    patience: Duration,
}

impl RemoteEmbedder {
    /// A client of `domain`'s `embed/text` service for `stage`, waiting at most
    /// `patience` for an answer.
    pub fn connect(domain: &str, stage: &str, patience: Duration) -> Result<Self, StageError> {
        let bus = Bus::open(domain, &format!("{stage}-embed"))?;
        let client = bus.request_client(EMBED_SERVICE)?;
        Ok(Self {
            client,
            _bus: bus,
            cache: TextCache::new(CLIENT_CACHE_ENTRIES),
            patience,
        })
    }

    pub fn cache_stats(&self) -> cgfm_embed::CacheStats {
        self.cache.stats()
    }

    fn ask(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, EmbedError> {
        let mut rows = Vec::with_capacity(texts.len());
        for chunk in texts.chunks(TEXTS_PER_REQUEST) {
            rows.extend(self.ask_once(chunk)?);
        }
        Ok(rows)
    }

    fn ask_once(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, EmbedError> {
        let failed = |reason: String| EmbedError::Service {
            service: EMBED_SERVICE.to_owned(),
            reason,
        };
        let request = encode(&EmbedRequest {
            requester_pid: std::process::id(),
            texts: texts.iter().map(|t| (*t).to_owned()).collect(),
        })
        .map_err(|e| failed(format!("request could not be encoded: {e}")))?;
        let started = Instant::now();
        let mut tries = 0u32;
        let mut warned = false;
        loop {
            tries += 1;
            let answer = self
                .client
                .request(&request, REQUEST_TIMEOUT.min(self.patience))
                .map_err(|e| failed(e.to_string()))?;
            if let Some(bytes) = answer {
                return match decode::<EmbedReply>(&bytes) {
                    Ok(EmbedReply::Embeddings(rows)) => checked(rows, texts.len()).map_err(failed),
                    Ok(EmbedReply::Failed(reason)) => Err(failed(format!("failed: {reason}"))),
                    Err(error) => Err(failed(format!("answered undecodable bytes: {error}"))),
                };
            }
            if started.elapsed() >= self.patience {
                return Err(failed(format!(
                    "did not answer within {:.1} s ({tries} tries); the stage that holds the \
                     text model (mapping) must be running in this domain",
                    self.patience.as_secs_f64()
                )));
            }
            // A graph's stages start together: the model's stage may need a moment.
            if !warned && started.elapsed() >= QUIET_WAIT {
                warned = true;
                tracing::warn!("no answer from `{EMBED_SERVICE}` for {QUIET_WAIT:?}; retrying");
            }
            std::thread::sleep(RETRY_PAUSE);
        }
    }
}

/// `rows` when there is one of [`EMBEDDING_DIM`] finite values per text.
fn checked(rows: Vec<Vec<f32>>, texts: usize) -> Result<Vec<Vec<f32>>, String> {
    if rows.len() != texts {
        return Err(format!(
            "answered {} embeddings for {texts} texts",
            rows.len()
        ));
    }
    if let Some(bad) = rows
        .iter()
        .position(|r| r.len() != EMBEDDING_DIM || r.iter().any(|x| !x.is_finite()))
    {
        return Err(format!(
            "answered embedding {bad} with {} values (expected {EMBEDDING_DIM} finite ones)",
            rows[bad].len()
        ));
    }
    Ok(rows)
}

impl Embed for RemoteEmbedder {
    fn embed_batch(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, EmbedError> {
        self.cache.embed_through(texts, |missing| self.ask(missing))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reply_of_the_wrong_shape_is_refused() {
        let row = vec![0.5; EMBEDDING_DIM];
        assert!(checked(vec![row.clone(), row.clone()], 2).is_ok());
        assert!(
            checked(vec![row.clone()], 2)
                .unwrap_err()
                .contains("1 embeddings for 2")
        );
        assert!(
            checked(vec![vec![0.5; 3]], 1)
                .unwrap_err()
                .contains("3 values")
        );
        let mut nan = row;
        nan[7] = f32::NAN;
        assert!(checked(vec![nan], 1).is_err());
    }
}
