//! The VLM reasoner inside real agent episodes on the simulator (needs the text embedder
//! from `scripts/setup.sh`, like the harness's other tests): with the endpoint down the
//! run is exactly the rule reasoner's run and every cycle is a counted fallback; with a
//! server that fails some calls, every failed call is one counted fallback.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::collections::HashSet;
use std::hash::{DefaultHasher, Hash, Hasher};
use std::net::TcpListener;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use cgfm_agent::Policy;
use cgfm_agent::reasoner::RuleReasoner;
use cgfm_embed::{EmbedderOptions, ModelPaths, TextEmbedder};
use cgfm_eval::report::SubtaskOutcome;
use cgfm_eval::runner::{RunConfig, run_episode, run_episode_with};
use cgfm_reason::local_server::{LocalRequest, completion, read_request, respond};
use cgfm_reason::{VlmConfig, VlmReasoner};
use cgfm_sim::episode::{Episode, EpisodeConfig, generate_episodes};
use cgfm_sim::generate::{GeneratorConfig, generate_house};
use cgfm_sim::scene::Scene;
use serde_json::Value;

fn embedder() -> Arc<TextEmbedder> {
    let paths = ModelPaths::discover()
        .unwrap_or_else(|e| panic!("these tests need the text embedder (scripts/setup.sh): {e}"));
    let options = EmbedderOptions {
        max_batch: 1,
        ..EmbedderOptions::default()
    };
    Arc::new(
        TextEmbedder::new(&paths, options).unwrap_or_else(|e| {
            panic!("these tests need the text embedder (scripts/setup.sh): {e}")
        }),
    )
}

fn house_and_episode() -> (Scene, Episode) {
    let scene = generate_house(&GeneratorConfig {
        seed: 5,
        target_objects: Some(50),
        ..Default::default()
    });
    let config = EpisodeConfig {
        seed: 5,
        subtasks: (2, 2),
        max_steps_per_subtask: 60,
        ..EpisodeConfig::default()
    };
    let episode = generate_episodes(&scene, 1, &config)
        .expect("episodes")
        .remove(0);
    (scene, episode)
}

fn run_config() -> RunConfig {
    let mut config = RunConfig::default();
    config.sim.camera.width = 160;
    config.sim.camera.height = 120;
    config.sim.detector.min_mask_px = 10;
    config
}

fn vlm_config(url: String) -> VlmConfig {
    VlmConfig {
        url,
        model: "test".into(),
        timeout_ms: 2_000,
        connect_timeout_ms: 200,
        retries: 1,
        backoff_initial_ms: 1,
        backoff_max_ms: 2,
        prompts_dir: PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/prompts"),
        circuit_breaker_failures: 0,
        ..VlmConfig::default()
    }
}

fn outcomes(results: Vec<cgfm_eval::runner::SubtaskResult>) -> Vec<SubtaskOutcome> {
    results.into_iter().map(|r| r.outcome).collect()
}

#[test]
fn with_the_endpoint_down_the_run_is_the_rule_run_and_every_cycle_a_fallback() {
    let (scene, episode) = house_and_episode();
    let (embedder, config) = (embedder(), run_config());
    let rule = outcomes(
        run_episode(&scene, &episode, Policy::Cgfm, &embedder, &config, false).expect("rule run"),
    );
    let port = TcpListener::bind("127.0.0.1:0")
        .expect("bind")
        .local_addr()
        .expect("addr")
        .port();
    let vlm = VlmReasoner::new(
        VlmConfig {
            circuit_breaker_failures: 2,
            ..vlm_config(format!("http://127.0.0.1:{port}/v1"))
        },
        RuleReasoner::new(config.rule),
    )
    .expect("reasoner");
    let stats = vlm.stats();
    let with_vlm = outcomes(
        run_episode_with(
            &scene,
            &episode,
            Policy::Cgfm,
            &embedder,
            &config,
            false,
            Box::new(vlm),
        )
        .expect("vlm run"),
    );
    // Same run; only the notes say who decided ("rule fallback (connect): …").
    let strip = |mut o: SubtaskOutcome| {
        if let Some(start) = o.end_reason.find("rule fallback (")
            && let Some(end) = o.end_reason[start..].find("): ")
        {
            o.end_reason.replace_range(start..start + end + 3, "");
        }
        o
    };
    assert_eq!(with_vlm.into_iter().map(strip).collect::<Vec<_>>(), rule);
    let s = stats.snapshot();
    assert!(s.decisions > 0);
    assert_eq!(s.decision_fallbacks, s.decisions);
    assert_eq!(s.verification_fallbacks, s.verifications);
    let counted: u32 = s.fallback_reasons.values().sum();
    assert_eq!(counted, s.decisions + s.verifications);
    assert!(
        s.fallback_reasons.contains_key("connect"),
        "{:?}",
        s.fallback_reasons
    );
    assert!(
        s.fallback_reasons.contains_key("circuit-open"),
        "{:?}",
        s.fallback_reasons
    );
}

/// Answers Explore / None / Yes by call kind; every third distinct request body (and its
/// retries) gets HTTP 500.
fn failing_server() -> (String, Arc<AtomicUsize>) {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
    let url = format!("http://{}/v1", listener.local_addr().expect("addr"));
    let injected = Arc::new(AtomicUsize::new(0));
    let counter = Arc::clone(&injected);
    let state = Mutex::new((0u64, HashSet::<u64>::new(), HashSet::<u64>::new()));
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let Some(LocalRequest { body, .. }) = read_request(&stream) else {
                continue;
            };
            let mut h = DefaultHasher::new();
            body.hash(&mut h);
            let key = h.finish();
            let fail = {
                let mut guard = state.lock().expect("state");
                let (distinct, seen, failing) = &mut *guard;
                if seen.insert(key) {
                    *distinct += 1;
                    if distinct.is_multiple_of(3) {
                        failing.insert(key);
                    }
                }
                failing.contains(&key)
            };
            if fail {
                counter.fetch_add(1, Ordering::SeqCst);
                respond(&mut stream, 500, "{\"error\":\"injected\"}");
                continue;
            }
            let request: Value = serde_json::from_slice(&body).unwrap_or(Value::Null);
            let text = request["messages"][1]["content"].to_string();
            let answer = if text.contains("Key subgraph:") {
                "Answer: Explore"
            } else if text.contains("Candidate: ") {
                "Answer: Yes"
            } else {
                "Answer: None"
            };
            respond(&mut stream, 200, &completion(answer, 100, 3));
        }
    });
    (url, injected)
}

#[test]
fn every_failed_call_is_one_counted_fallback() {
    let (scene, episode) = house_and_episode();
    let (embedder, config) = (embedder(), run_config());
    let (url, injected) = failing_server();
    let vlm = VlmReasoner::new(vlm_config(url), RuleReasoner::new(config.rule)).expect("reasoner");
    let stats = vlm.stats();
    let results = run_episode_with(
        &scene,
        &episode,
        Policy::Cgfm,
        &embedder,
        &config,
        false,
        Box::new(vlm),
    )
    .expect("vlm run");
    assert_eq!(results.len(), 2);
    let s = stats.snapshot();
    let injected = injected.load(Ordering::SeqCst);
    assert!(
        injected > 0,
        "the run made too few calls to inject a failure"
    );
    // Each failed call used its attempt and its one retry.
    let failed_calls = s.fallback_reasons.get("http-status").copied().unwrap_or(0) as usize;
    assert_eq!(failed_calls * 2, injected, "{:?}", s.fallback_reasons);
    let summary = s.summary();
    assert_eq!(summary.failed_attempts, injected);
    assert_eq!(
        summary.prompt_tokens,
        100 * (summary.attempts - summary.failed_attempts) as u64
    );
    // Successful cycles were decided by the VLM: Explore, as scripted.
    assert!(s.answers.get("explore").copied().unwrap_or(0) > 0);
    assert!(s.decisions > s.decision_fallbacks);
}
