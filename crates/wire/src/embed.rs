//! The text-embedding service `embed/text` ([`EmbedRequest`] → [`EmbedReply`]).
//!
//! One process of a graph holds the text model (mapping, which embeds every detection);
//! the others that need text features (reasoning: goals, node contexts, attribute words)
//! ask it, so that the graph loads ONNX Runtime and MiniLM once. The answer is the same
//! vector the model gives the text embedded alone, so a client's results equal those of a
//! process with its own model bit for bit.

use serde::{Deserialize, Serialize};

use crate::{Channel, Delivery, Message};

/// The request-response service that embeds texts.
pub const EMBED_SERVICE: &str = "embed/text";

/// Texts one request may carry: a decision's new context texts fit many times over.
pub const MAX_TEXTS_PER_REQUEST: usize = 256;

/// Bytes one text may have (the model reads at most 128 tokens of it).
pub const MAX_TEXT_BYTES: usize = 4096;

/// Texts to embed, in order.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct EmbedRequest {
    /// Who asks (for logs).
    pub requester_pid: u32,
    pub texts: Vec<String>,
}

impl EmbedRequest {
    /// Why a server must decline this request, if it must: too many texts, a text too
    /// long, or none at all.
    pub fn refusal(&self) -> Option<String> {
        if self.texts.is_empty() {
            return Some("no texts".to_owned());
        }
        if self.texts.len() > MAX_TEXTS_PER_REQUEST {
            return Some(format!(
                "{} texts, at most {MAX_TEXTS_PER_REQUEST} per request",
                self.texts.len()
            ));
        }
        self.texts
            .iter()
            .position(|t| t.len() > MAX_TEXT_BYTES)
            .map(|i| {
                format!(
                    "text {i} has {} bytes, at most {MAX_TEXT_BYTES}",
                    self.texts[i].len()
                )
            })
    }
}

impl Message for EmbedRequest {
    const CHANNEL: Channel = Channel {
        name: EMBED_SERVICE,
        delivery: Delivery::LatestOnly,
    };
    const SCHEMA_ID: u16 = 24;
    const VERSION: u16 = 1;
}

/// One embedding per requested text, in the request's order; or why there is none.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum EmbedReply {
    Embeddings(Vec<Vec<f32>>),
    /// The server's model failed on these texts (the message says how).
    Failed(String),
}

impl Message for EmbedReply {
    const CHANNEL: Channel = Channel {
        name: EMBED_SERVICE,
        delivery: Delivery::LatestOnly,
    };
    const SCHEMA_ID: u16 = 25;
    const VERSION: u16 = 1;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(texts: &[&str]) -> EmbedRequest {
        EmbedRequest {
            requester_pid: 1,
            texts: texts.iter().map(|t| (*t).to_owned()).collect(),
        }
    }

    #[test]
    fn a_server_declines_empty_oversized_and_overlong_requests() {
        assert_eq!(request(&["mug", "a red mug"]).refusal(), None);
        assert_eq!(request(&[]).refusal().as_deref(), Some("no texts"));
        let many = vec!["mug"; MAX_TEXTS_PER_REQUEST + 1];
        assert!(
            request(&many)
                .refusal()
                .is_some_and(|r| r.contains("257 texts"))
        );
        let long = "x".repeat(MAX_TEXT_BYTES + 1);
        assert!(
            request(&["mug", &long])
                .refusal()
                .is_some_and(|r| r.starts_with("text 1 has 4097 bytes"))
        );
    }
}
