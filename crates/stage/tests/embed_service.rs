//! The `embed/text` service over the real bus: a [`RemoteEmbedder`] gets what the
//! server's embedder returns (and asks once per text), and without a server it fails
//! after its patience with an error that names the service, instead of hanging.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use cgfm_bus::Bus;
use cgfm_embed::{EMBEDDING_DIM, Embed, EmbedError};
use cgfm_stage::{RemoteEmbedder, StageError, answer_embed_request};
use cgfm_wire::embed::{EMBED_SERVICE, EmbedReply, EmbedRequest};
use cgfm_wire::{decode, encode};

/// The text's length in the first component.
struct Lengths;

impl Embed for Lengths {
    fn embed_batch(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, EmbedError> {
        Ok(texts
            .iter()
            .map(|t| {
                let mut row = vec![0.0; EMBEDDING_DIM];
                row[0] = t.len() as f32;
                row
            })
            .collect())
    }
}

fn request(texts: &[&str]) -> Vec<u8> {
    encode(&EmbedRequest {
        requester_pid: 1,
        texts: texts.iter().map(|t| (*t).to_owned()).collect(),
    })
    .unwrap()
}

#[test]
fn a_request_is_answered_in_order_and_a_refused_one_says_why() {
    let answered = answer_embed_request(&Lengths, &request(&["mug", "sofa"])).unwrap();
    assert_eq!(answered.texts, 2);
    let EmbedReply::Embeddings(rows) = decode::<EmbedReply>(&answered.reply).unwrap() else {
        panic!("embeddings expected");
    };
    assert_eq!((rows[0][0], rows[1][0]), (3.0, 4.0));
    let refused = answer_embed_request(&Lengths, &request(&[])).unwrap();
    assert_eq!(refused.texts, 0);
    assert_eq!(
        decode::<EmbedReply>(&refused.reply).unwrap(),
        EmbedReply::Failed("request refused: no texts".to_owned())
    );
    let garbage = answer_embed_request(&Lengths, b"not an envelope").unwrap_err();
    assert!(matches!(garbage, StageError::BadInput { .. }), "{garbage}");
}

#[test]
fn a_remote_embedder_gets_the_servers_vectors_and_caches_them() {
    let domain = format!("stage-embed-{}", std::process::id());
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = mpsc::channel();
    let server = {
        let (domain, stop) = (domain.clone(), Arc::clone(&stop));
        std::thread::spawn(move || {
            let bus = Bus::open(&domain, "server").expect("server node");
            let server = bus.request_server(EMBED_SERVICE).expect("server");
            ready_tx.send(()).expect("ready");
            let mut texts = 0;
            while !stop.load(Ordering::Relaxed) {
                server
                    .serve_pending(|request| {
                        let answered = answer_embed_request(&Lengths, request).ok()?;
                        texts += answered.texts;
                        Some(answered.reply)
                    })
                    .expect("serve");
                std::thread::sleep(Duration::from_millis(1));
            }
            texts
        })
    };
    ready_rx.recv().expect("server up");
    let client = RemoteEmbedder::connect(&domain, "client", Duration::from_secs(5)).unwrap();
    let rows = client.embed_batch(&["mug", "sofa", "mug"]).unwrap();
    assert_eq!((rows[0][0], rows[1][0], rows[2][0]), (3.0, 4.0, 3.0));
    assert_eq!(client.embed("sofa").unwrap()[0], 4.0);
    // 40 new texts cross in two requests and come back in order.
    let many: Vec<String> = (0..40).map(|i| "x".repeat(i + 1)).collect();
    let refs: Vec<&str> = many.iter().map(String::as_str).collect();
    let rows = client.embed_batch(&refs).unwrap();
    assert!(rows.iter().enumerate().all(|(i, r)| r[0] == (i + 1) as f32));
    stop.store(true, Ordering::Relaxed);
    // "mug" and "sofa" once each, then the 40 (of which "xxx" and "xxxx" are new texts
    // too: the cache is by text, not by length).
    assert_eq!(server.join().expect("server thread"), 42);
    assert_eq!(client.cache_stats().entries, 42);
}

#[test]
fn without_a_server_a_remote_embedder_fails_after_its_patience_and_names_the_service() {
    let domain = format!("stage-embed-none-{}", std::process::id());
    let client = RemoteEmbedder::connect(&domain, "client", Duration::from_millis(300)).unwrap();
    let started = Instant::now();
    let error = client.embed("mug").unwrap_err().to_string();
    let waited = started.elapsed();
    assert!(
        error.contains(EMBED_SERVICE) && error.contains("did not answer"),
        "{error}"
    );
    assert!(
        waited >= Duration::from_millis(300) && waited < Duration::from_secs(3),
        "waited {waited:?}"
    );
}
