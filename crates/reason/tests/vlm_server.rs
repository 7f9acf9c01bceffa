//! The VLM reasoner against a local chat-completions server that replays scripted
//! answers: well-formed, markdown-wrapped, garbage, HTTP errors, a hang past the timeout
//! and a closed port. Each leads to the specified decision or to the rule fallback; the
//! request bodies are checked (images as data URLs, key subgraph and memory in the
//! prompt, image budget).

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::net::{TcpListener, TcpStream};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use base64::Engine as _;
use cgfm_agent::goal::{GoalSpec, Modality};
use cgfm_agent::memory::{DecisionMemory, DecisionRecord, DestinationKind, VisitOutcome};
use cgfm_agent::reasoner::{
    Candidate, Decision, DecisionContext, Reasoner, RuleReasoner, VerificationEvidence,
    ViewEvidence,
};
use cgfm_core::camera::t_world_camera;
use cgfm_core::detection::{Detection, ImageCrop, ObservationView};
use cgfm_core::graph::{
    GraphDelta, NodeId, SceneEdge, SceneGraph, SceneNode, SpatialRelation, VerificationOutcome,
};
use cgfm_reason::local_server::{completion, read_request, respond};
use cgfm_reason::{VlmConfig, VlmReasoner};
use nalgebra::{Point3, Vector3};
use serde_json::Value;

// ---------------------------------------------------------------------------------
// Scripted server

#[derive(Clone, Debug)]
enum Reply {
    /// 200 with this assistant content and a usage block.
    Content(&'static str),
    /// Any status with a plain body.
    Status(u16, &'static str),
    /// Read the request, then say nothing for this long.
    Hang(Duration),
    /// Read the request, then close the connection without an answer.
    Close,
}

struct Server {
    url: String,
    requests: Arc<Mutex<Vec<Value>>>,
}

impl Server {
    /// Replies in script order; the last reply repeats once the script is used up.
    fn start(script: Vec<Reply>) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
        let url = format!("http://{}/v1", listener.local_addr().expect("addr"));
        let requests = Arc::new(Mutex::new(Vec::new()));
        let recorded = Arc::clone(&requests);
        std::thread::spawn(move || {
            for (hit, stream) in listener.incoming().enumerate() {
                let Ok(stream) = stream else { continue };
                let reply = script[hit.min(script.len() - 1)].clone();
                let recorded = Arc::clone(&recorded);
                std::thread::spawn(move || serve_one(stream, reply, &recorded));
            }
        });
        Self { url, requests }
    }

    fn requests(&self) -> Vec<Value> {
        self.requests.lock().expect("requests").clone()
    }
}

fn serve_one(mut stream: TcpStream, reply: Reply, recorded: &Mutex<Vec<Value>>) {
    let Some(request) = read_request(&stream) else {
        return;
    };
    assert!(
        request
            .request_line
            .starts_with("POST /v1/chat/completions "),
        "{}",
        request.request_line
    );
    let json: Value = serde_json::from_slice(&request.body).expect("request body is JSON");
    let prompt_tokens = request.body.len() as u64 / 4;
    recorded.lock().expect("record").push(json);
    match reply {
        Reply::Content(content) => {
            respond(&mut stream, 200, &completion(content, prompt_tokens, 7))
        }
        Reply::Status(status, text) => respond(&mut stream, status, text),
        Reply::Hang(duration) => std::thread::sleep(duration),
        Reply::Close => {}
    }
}

/// Every text part of the user message, joined.
fn user_text(request: &Value) -> String {
    request["messages"][1]["content"]
        .as_array()
        .expect("content parts")
        .iter()
        .filter_map(|p| p["text"].as_str())
        .collect::<Vec<_>>()
        .join("")
}

/// The image URLs of the user message.
fn image_urls(request: &Value) -> Vec<String> {
    request["messages"][1]["content"]
        .as_array()
        .expect("content parts")
        .iter()
        .filter(|p| p["type"] == "image_url")
        .map(|p| p["image_url"]["url"].as_str().expect("url").to_owned())
        .collect()
}

fn assert_png_data_url(url: &str) {
    let b64 = url
        .strip_prefix("data:image/png;base64,")
        .unwrap_or_else(|| panic!("not a PNG data URL: {}", &url[..url.len().min(40)]));
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(b64)
        .expect("base64");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
}

// ---------------------------------------------------------------------------------
// A small scene: mug 0 on table 1 (frames 10, 11), chair 2 next to the table (frame
// 12), and far away a sink 3 with a towel 4 (frame 20).

fn crop(value: u8) -> ImageCrop {
    ImageCrop {
        width: 4,
        height: 4,
        rgb: vec![value; 48],
    }
}

fn view(frame_seq: u64, quality: f32, bbox_px: [u32; 4]) -> ObservationView {
    ObservationView {
        frame_seq,
        t_world_camera: t_world_camera(0.0, 0.0, 0.0, 1.2),
        bbox_px,
        quality,
        crop: Some(crop(40 + frame_seq as u8)),
    }
}

fn node(
    id: u64,
    category: &str,
    attributes: &[&str],
    x: f64,
    views: Vec<ObservationView>,
) -> SceneNode {
    SceneNode {
        id: NodeId(id),
        category: category.into(),
        category_votes: Default::default(),
        attributes: attributes.iter().map(|a| a.to_string()).collect(),
        position_m: Point3::new(x, 0.0, 0.5),
        extent_m: Vector3::new(0.4, 0.4, 0.4),
        feature: vec![],
        views,
        observation_count: 1,
        first_seen_seq: 0,
        last_seen_seq: 0,
        verification: Default::default(),
    }
}

fn scene() -> SceneGraph {
    let mut g = SceneGraph::new();
    let nodes = [
        node(
            0,
            "mug",
            &["red"],
            1.0,
            vec![view(10, 2.0, [0, 0, 4, 4]), view(11, 1.0, [8, 0, 12, 4])],
        ),
        node(
            1,
            "table",
            &[],
            1.2,
            vec![view(10, 1.0, [4, 4, 8, 8]), view(12, 1.0, [0, 0, 4, 4])],
        ),
        node(2, "chair", &[], 1.8, vec![view(12, 1.0, [10, 0, 14, 4])]),
        node(3, "sink", &[], 9.0, vec![view(20, 1.0, [0, 0, 4, 4])]),
        node(4, "towel", &[], 9.3, vec![view(20, 1.0, [6, 0, 10, 4])]),
    ];
    for n in nodes {
        g.apply(&GraphDelta::UpsertNode(n)).expect("node");
    }
    for (a, b, relation) in [
        (0, 1, SpatialRelation::On),
        (2, 1, SpatialRelation::NextTo),
        (4, 3, SpatialRelation::Near),
    ] {
        g.apply(&GraphDelta::UpsertEdge(SceneEdge {
            source: NodeId(a),
            target: NodeId(b),
            relation,
            distance_m: 0.5,
        }))
        .expect("edge");
    }
    g
}

fn candidates() -> Vec<Candidate> {
    [
        (0, "mug", "red mug", 0.45, 0.95),
        (1, "table", "table", 0.0, 0.2),
        (2, "chair", "chair", 0.0, 0.1),
        (3, "sink", "sink", 0.0, 0.3),
        (4, "towel", "towel", 0.0, 0.2),
    ]
    .into_iter()
    .map(
        |(id, category, description, relevance, similarity)| Candidate {
            node_id: NodeId(id),
            category: category.into(),
            description: description.into(),
            relevance,
            similarity,
            rejected: false,
            distance_m: Some(2.0 + id as f64),
            observations: 3,
        },
    )
    .collect()
}

fn memory() -> DecisionMemory {
    let mut memory = DecisionMemory::new();
    memory.push(DecisionRecord {
        cycle: 1,
        kind: DestinationKind::Object,
        node_id: Some(7),
        category: Some("cup".into()),
        excerpt: "looked like a mug".into(),
        outcome: VisitOutcome::Rejected,
    });
    memory
}

fn prompts_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/prompts")
}

fn config(url: &str) -> VlmConfig {
    VlmConfig {
        url: url.to_owned(),
        model: "test-vlm".into(),
        timeout_ms: 300,
        connect_timeout_ms: 200,
        retries: 1,
        backoff_initial_ms: 20,
        backoff_max_ms: 40,
        prompts_dir: prompts_dir(),
        residual_selection: false,
        circuit_breaker_failures: 0,
        ..VlmConfig::default()
    }
}

fn reasoner(config: VlmConfig) -> VlmReasoner {
    VlmReasoner::new(config, RuleReasoner::default()).expect("reasoner")
}

const CATEGORY_GOAL: &str = "mug";

fn decide_with(
    reasoner: &mut dyn Reasoner,
    goal: &GoalSpec,
    graph: &SceneGraph,
    memory: &DecisionMemory,
) -> Decision {
    let candidates = candidates();
    reasoner.decide(&DecisionContext {
        cycle: 3,
        modality: goal.modality(),
        goal_text: CATEGORY_GOAL,
        candidates: &candidates,
        memory,
        graph: Some(graph),
        goal: Some(goal),
    })
}

fn category_goal() -> GoalSpec {
    GoalSpec::Category {
        category: CATEGORY_GOAL.into(),
    }
}

fn decide(reasoner: &mut dyn Reasoner) -> Decision {
    decide_with(reasoner, &category_goal(), &scene(), &memory())
}

/// What the rule reasoner alone decides on the same inputs.
fn rule_decision() -> Decision {
    decide(&mut RuleReasoner::default())
}

fn object_of(decision: &Decision) -> Option<u64> {
    match decision {
        Decision::Object { node_id, .. } => Some(node_id.0),
        Decision::Explore { .. } => None,
    }
}

fn excerpt_of(decision: &Decision) -> &str {
    match decision {
        Decision::Object { excerpt, .. } | Decision::Explore { excerpt } => excerpt,
    }
}

// ---------------------------------------------------------------------------------

#[test]
fn well_formed_answers_drive_selection_and_decision_and_requests_carry_the_key_subgraph() {
    let server = Server::start(vec![
        Reply::Content("A towel is usually next to a sink.\nAnswer: 4"),
        Reply::Content("The red mug rests on the table in image 1.\nAnswer: Object 0"),
    ]);
    let mut vlm = reasoner(VlmConfig {
        residual_selection: true,
        ..config(&server.url)
    });
    let stats = vlm.stats();
    let decision = decide(&mut vlm);
    assert_eq!(object_of(&decision), Some(0));
    assert!(
        excerpt_of(&decision).starts_with("vlm Object 0: The red mug rests"),
        "{}",
        excerpt_of(&decision)
    );

    let requests = server.requests();
    assert_eq!(requests.len(), 2, "one selection call, one decision call");
    assert_eq!(requests[0]["model"], "test-vlm");
    let selection = user_text(&requests[0]);
    // The residual graph: everything outside seed {0, 1}: chair 2, sink 3, towel 4.
    for line in ["2: chair", "3: sink", "4: towel, at (9.3, 0.0) m, near [3]"] {
        assert!(
            selection.contains(line),
            "{line:?} missing in selection prompt:\n{selection}"
        );
    }
    assert!(
        !selection.contains("0: mug"),
        "seed nodes are not in the residual graph"
    );

    let decision_prompt = user_text(&requests[1]);
    for needle in [
        "find any object of the category \"mug\"",
        "- node 7 (cup): rejected", // decision memory
        "- Object 0: red mug; at (1.0, 0.0) m; relevance 0.45; 2.0 m to walk; relevant",
        "- Object 1: table", // one-hop neighbour of the relevant mug
        "- Object 4: towel", // selected from the residual graph
        "- Object 3: sink",  // the towel's neighbour
        "- Object 0 on Object 1",
        "- Object 4 near Object 3",
        "Image 1 (frame 10; shows Object 0, Object 1)",
    ] {
        assert!(
            decision_prompt.contains(needle),
            "{needle:?} missing in decision prompt:\n{decision_prompt}"
        );
    }
    // Chair 2 is a neighbour of a neighbour only: pruned.
    assert!(!decision_prompt.contains("Object 2"), "{decision_prompt}");
    let urls = image_urls(&requests[1]);
    // Frame 10 covers mug, table and their edge; frame 20 covers towel, sink and theirs.
    assert_eq!(urls.len(), 2);
    urls.iter().for_each(|u| assert_png_data_url(u));
    assert!(decision_prompt.contains("Image 2 (frame 20; shows Object 3, Object 4)"));

    let summary = stats.summary();
    assert_eq!((summary.decisions, summary.decision_fallbacks), (1, 0));
    assert_eq!(summary.attempts, 2);
    assert_eq!(summary.per_kind["selection"].count, 1);
    assert_eq!(summary.per_kind["decision"].count, 1);
    assert!(
        summary.prompt_tokens > 100 && summary.completion_tokens == 14,
        "{summary:?}"
    );
    assert!(summary.latency.max_ms > 0.0);
}

#[test]
fn the_image_budget_bounds_the_images_sent() {
    let server = Server::start(vec![Reply::Content("Answer: Explore")]);
    let mut cfg = config(&server.url);
    cfg.key_subgraph.image_budget = 1;
    let mut vlm = reasoner(cfg);
    let decision = decide(&mut vlm);
    assert_eq!(object_of(&decision), None);
    assert!(excerpt_of(&decision).starts_with("vlm Explore"));
    let requests = server.requests();
    assert_eq!(image_urls(&requests[0]).len(), 1);
}

#[test]
fn markdown_wrapped_and_image_answers_are_understood() {
    let server = Server::start(vec![
        Reply::Content("```markdown\nThe goal is visible.\n\n**Answer:** Image 1, mug\n```"),
        Reply::Content("<think>\nObject 0 could be it, or not.\n</think>\n\n## Explore"),
        Reply::Content("{\"answer\": \"Object 1\"}"),
    ]);
    let mut vlm = reasoner(config(&server.url));
    let stats = vlm.stats();
    let first = decide(&mut vlm);
    assert_eq!(
        object_of(&first),
        Some(0),
        "image 1 shows the mug and the table; the mug is meant"
    );
    assert!(
        excerpt_of(&first).starts_with("vlm Image 1 (frame 10) → Object 0"),
        "{}",
        excerpt_of(&first)
    );
    assert_eq!(object_of(&decide(&mut vlm)), None);
    assert_eq!(object_of(&decide(&mut vlm)), Some(1));
    let s = stats.snapshot();
    assert_eq!(s.decision_fallbacks, 0);
    assert_eq!(
        s.answers,
        [
            ("explore".to_owned(), 1),
            ("image".to_owned(), 1),
            ("object".to_owned(), 1)
        ]
        .into()
    );
}

#[test]
fn garbage_and_invalid_answers_fall_back_to_the_rule_reasoner_after_retries() {
    for answer in [
        "I like turtles.",
        "Answer: Object 99",    // not in the key subgraph
        "Object 0 or Object 1", // ambiguous
        "Answer: Image 5, mug", // no such image
    ] {
        let server = Server::start(vec![Reply::Content(answer)]);
        let mut vlm = reasoner(config(&server.url));
        let stats = vlm.stats();
        let decision = decide(&mut vlm);
        assert_eq!(
            object_of(&decision),
            object_of(&rule_decision()),
            "{answer}"
        );
        assert!(
            excerpt_of(&decision).starts_with("rule fallback (garbage)"),
            "{}",
            excerpt_of(&decision)
        );
        let requests = server.requests();
        assert_eq!(
            requests.len(),
            2,
            "one attempt and one retry for {answer:?}"
        );
        // The retry shows the model its answer and asks again in the expected format.
        let messages = requests[1]["messages"].as_array().expect("messages");
        assert_eq!(messages.len(), 4);
        assert_eq!(messages[2]["role"], "assistant");
        assert_eq!(messages[2]["content"], answer);
        let correction = messages[3]["content"].as_str().expect("correction");
        assert!(
            correction.starts_with("That answer could not be used"),
            "{correction}"
        );
        assert!(correction.contains("Answer: Explore"), "{correction}");
        assert_eq!(requests[0]["messages"].as_array().map(Vec::len), Some(2));
        let s = stats.snapshot();
        assert_eq!((s.decisions, s.decision_fallbacks), (1, 1));
        assert_eq!(s.fallback_reasons["garbage"], 1);
    }
}

#[test]
fn rejected_objects_cannot_be_chosen() {
    let server = Server::start(vec![Reply::Content("Answer: Object 0")]);
    let mut vlm = reasoner(config(&server.url));
    let mut candidates = candidates();
    candidates[0].rejected = true;
    let (graph, memory, goal) = (scene(), memory(), category_goal());
    let decision = vlm.decide(&DecisionContext {
        cycle: 1,
        modality: Modality::Category,
        goal_text: CATEGORY_GOAL,
        candidates: &candidates,
        memory: &memory,
        graph: Some(&graph),
        goal: Some(&goal),
    });
    assert!(excerpt_of(&decision).starts_with("rule fallback (garbage)"));
    assert_eq!(
        object_of(&decision),
        None,
        "the rule reasoner skips the rejected mug"
    );
}

#[test]
fn server_errors_are_retried_and_client_errors_are_not() {
    let server = Server::start(vec![Reply::Status(500, "internal error")]);
    let mut vlm = reasoner(config(&server.url));
    let stats = vlm.stats();
    let decision = decide(&mut vlm);
    assert_eq!(object_of(&decision), object_of(&rule_decision()));
    assert!(excerpt_of(&decision).starts_with("rule fallback (http-status)"));
    assert_eq!(server.requests().len(), 2);
    assert_eq!(stats.summary().failed_attempts, 2);

    let server = Server::start(vec![Reply::Status(401, "{\"error\": \"bad key\"}")]);
    let mut vlm = reasoner(config(&server.url));
    let decision = decide(&mut vlm);
    assert!(excerpt_of(&decision).starts_with("rule fallback (http-status)"));
    assert_eq!(server.requests().len(), 1, "401 is not retried");
}

#[test]
fn a_hang_past_the_timeout_and_a_dropped_connection_fall_back_in_bounded_time() {
    let server = Server::start(vec![Reply::Hang(Duration::from_secs(5))]);
    let mut vlm = reasoner(config(&server.url));
    let stats = vlm.stats();
    let started = Instant::now();
    let decision = decide(&mut vlm);
    let elapsed = started.elapsed();
    assert!(
        excerpt_of(&decision).starts_with("rule fallback (timeout)"),
        "{}",
        excerpt_of(&decision)
    );
    assert_eq!(object_of(&decision), object_of(&rule_decision()));
    // Two attempts of 300 ms and one 20 ms backoff, far below the 5 s hang.
    assert!(elapsed < Duration::from_millis(1500), "{elapsed:?}");
    assert_eq!(stats.summary().fallback_reasons["timeout"], 1);
    assert_eq!(server.requests().len(), 2);

    let server = Server::start(vec![Reply::Close]);
    let mut vlm = reasoner(config(&server.url));
    let decision = decide(&mut vlm);
    assert!(
        excerpt_of(&decision).starts_with("rule fallback ("),
        "{}",
        excerpt_of(&decision)
    );
    assert_eq!(object_of(&decision), object_of(&rule_decision()));
}

#[test]
fn a_closed_port_falls_back_and_opens_the_circuit() {
    let port = {
        let l = TcpListener::bind("127.0.0.1:0").expect("bind");
        l.local_addr().expect("addr").port()
    };
    let mut vlm = reasoner(VlmConfig {
        circuit_breaker_failures: 2,
        circuit_breaker_cooldown_cycles: 3,
        residual_selection: true,
        ..config(&format!("http://127.0.0.1:{port}/v1"))
    });
    let stats = vlm.stats();
    let rule = object_of(&rule_decision());
    let mut reasons = Vec::new();
    for _ in 0..6 {
        let decision = decide(&mut vlm);
        assert_eq!(object_of(&decision), rule);
        let e = excerpt_of(&decision);
        reasons.push(e[e.find('(').unwrap_or(0) + 1..e.find(')').unwrap_or(0)].to_owned());
    }
    assert_eq!(
        reasons,
        [
            "connect",
            "connect",
            "circuit-open",
            "circuit-open",
            "circuit-open",
            "connect"
        ]
    );
    let s = stats.snapshot();
    assert_eq!((s.decisions, s.decision_fallbacks), (6, 6));
    // Three cycles tried the endpoint (the selection call, two attempts each); the
    // decision call is skipped once the selection call found the endpoint down.
    assert_eq!(s.calls.len(), 6);
    assert!(
        s.calls
            .iter()
            .all(|c| c.error.as_deref() == Some("connect"))
    );
}

fn detection(category: &str, bbox_px: [u32; 4], value: u8) -> Detection {
    Detection {
        category: category.into(),
        attributes: vec![],
        score: 0.9,
        centroid_world: Point3::new(1.0, 0.0, 0.5),
        extent_world_m: Vector3::new(0.2, 0.2, 0.2),
        feature: vec![],
        view: ObservationView {
            frame_seq: 30,
            t_world_camera: t_world_camera(0.0, 0.0, 0.0, 1.2),
            bbox_px,
            quality: 1.0,
            crop: Some(crop(value)),
        },
    }
}

fn evidence(tried: u32, max: u32, with_pixels: bool) -> VerificationEvidence {
    let mut detections = vec![
        (NodeId(0), detection("mug", [10, 10, 14, 14], 200)),
        (NodeId(1), detection("table", [20, 10, 24, 14], 90)),
    ];
    if !with_pixels {
        detections.iter_mut().for_each(|(_, d)| d.view.crop = None);
    }
    VerificationEvidence {
        node_id: NodeId(0),
        modality: Modality::Category,
        best_similarity: Some(0.7),
        viewpoints_tried: tried,
        max_viewpoints: max,
        view: ViewEvidence {
            width_px: 64,
            height_px: 48,
            detections,
        },
    }
}

#[test]
fn verification_outcomes_exhaustion_and_fallback() {
    let server = Server::start(vec![
        Reply::Content("Answer: Object 0"),
        Reply::Content("It is a red mug.\nAnswer: Yes"),
        Reply::Content("Partly occluded by the table.\nAnswer: No-Uncertain"),
        Reply::Content("**No-Uncertain**"),
        Reply::Content("That is a bowl.\nAnswer: No-Confirmed"),
        Reply::Content("No."),
    ]);
    let mut vlm = reasoner(config(&server.url));
    let stats = vlm.stats();
    assert_eq!(object_of(&decide(&mut vlm)), Some(0));

    let yes = vlm.verify(&evidence(1, 2, true));
    assert_eq!(yes.outcome, VerificationOutcome::Yes);
    assert_eq!(yes.note, "vlm yes: It is a red mug.");
    assert_eq!(
        vlm.verify(&evidence(1, 2, true)).outcome,
        VerificationOutcome::NoUncertain
    );
    // No-Uncertain at the last viewpoint: every viewpoint is exhausted, rejected.
    let last = vlm.verify(&evidence(2, 2, true));
    assert_eq!(last.outcome, VerificationOutcome::NoConfirmed);
    assert!(
        last.note.contains("all viewpoints exhausted"),
        "{}",
        last.note
    );
    assert_eq!(
        vlm.verify(&evidence(1, 2, true)).outcome,
        VerificationOutcome::NoConfirmed
    );
    // A bare "No" (twice): the rule reasoner verifies by similarity (0.7: uncertain).
    let fallback = vlm.verify(&evidence(1, 2, true));
    assert_eq!(
        fallback.outcome,
        RuleReasoner::default()
            .verify(&evidence(1, 2, true))
            .outcome
    );
    assert!(
        fallback.note.starts_with("rule fallback (garbage)"),
        "{}",
        fallback.note
    );

    let requests = server.requests();
    assert_eq!(requests.len(), 7);
    let verification = user_text(&requests[1]);
    assert!(
        verification.contains("Candidate: Object 0: red mug (category mug)"),
        "{verification}"
    );
    assert!(verification.contains("viewpoint 1 of at most 2"));
    let urls = image_urls(&requests[1]);
    assert_eq!(
        urls.len(),
        2,
        "the current view and the candidate's close-up"
    );
    urls.iter().for_each(|u| assert_png_data_url(u));
    let s = stats.snapshot();
    assert_eq!((s.verifications, s.verification_fallbacks), (5, 1));
    assert_eq!(s.answers["no-uncertain-exhausted"], 1);
}

#[test]
fn verification_without_pixels_or_goal_uses_the_rule_reasoner() {
    let server = Server::start(vec![Reply::Content("Answer: Explore")]);
    let mut vlm = reasoner(config(&server.url));
    let no_goal = vlm.verify(&evidence(1, 2, true));
    assert!(no_goal.note.starts_with("rule fallback (no-goal)"));
    decide(&mut vlm);
    let no_pixels = vlm.verify(&evidence(1, 2, false));
    assert!(no_pixels.note.starts_with("rule fallback (no-image)"));
    assert_eq!(
        server.requests().len(),
        1,
        "only the decision reached the server"
    );
}

#[test]
fn image_goals_attach_the_goal_image() {
    let server = Server::start(vec![Reply::Content("Answer: Object 0")]);
    let mut vlm = reasoner(config(&server.url));
    let goal = GoalSpec::Image {
        detections: vec![detection("mug", [20, 16, 24, 20], 220)],
        width_px: 48,
        height_px: 36,
    };
    let decision = decide_with(&mut vlm, &goal, &scene(), &memory());
    assert_eq!(object_of(&decision), Some(0));
    let request = &server.requests()[0];
    let text = user_text(request);
    assert!(
        text.contains("shown in the centre of the goal image"),
        "{text}"
    );
    assert!(text.contains("Goal image:"), "{text}");
    // The goal image comes first, then the key subgraph's one image (frame 10).
    let urls = image_urls(request);
    assert_eq!(urls.len(), 2);
    let goal_png = base64::engine::general_purpose::STANDARD
        .decode(urls[0].trim_start_matches("data:image/png;base64,"))
        .expect("base64");
    let reader = png::Decoder::new(std::io::Cursor::new(goal_png))
        .read_info()
        .expect("png");
    assert_eq!((reader.info().width, reader.info().height), (48, 36));
}

#[test]
fn without_a_graph_the_candidates_are_listed_as_text() {
    let server = Server::start(vec![Reply::Content("Answer: Object 0")]);
    let mut vlm = reasoner(config(&server.url));
    let (candidates, memory) = (candidates(), memory());
    let decision = vlm.decide(&DecisionContext {
        cycle: 1,
        modality: Modality::Category,
        goal_text: CATEGORY_GOAL,
        candidates: &candidates,
        memory: &memory,
        graph: None,
        goal: None,
    });
    assert_eq!(object_of(&decision), Some(0));
    let request = &server.requests()[0];
    assert!(user_text(request).contains("- Object 0: red mug"));
    assert!(image_urls(request).is_empty());
}
