//! A scripted stand-in for a VLM server, for exercising `cgfm eval --reasoner vlm`
//! end to end without a model. It is NOT a model: it speaks the chat-completions
//! protocol on 127.0.0.1 and answers from the prompt text by fixed rules —
//!
//! - selection prompts: `Answer: None`;
//! - decision prompts: the listed `relevant` object with the highest relevance (at least
//!   `--min-relevance`) that is not marked REJECTED, else `Explore`;
//! - verification prompts: `Yes` if the candidate's category word occurs in the goal
//!   text, else `No-Confirmed`.
//!
//! Failure injection: every `--fail-every`-th distinct request body (and every retry of
//! it, so the whole call fails) gets `--failure` (500, garbage, hang or close). Each
//! request is logged on stdout as one line, so injected failures can be counted and
//! compared with the reasoner's fallback counters.
//!
//! `cargo run -p cgfm-reason --example scripted_vlm -- --port 8011 --fail-every 5`

use std::collections::HashSet;
use std::hash::{DefaultHasher, Hash, Hasher};
use std::io::Write;
use std::net::TcpListener;
use std::time::Duration;

use cgfm_reason::local_server::{LocalRequest, completion, read_request, respond};
use serde_json::Value;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Failure {
    Status500,
    Garbage,
    Hang,
    Close,
}

struct Options {
    port: u16,
    fail_every: u64,
    failure: Failure,
    hang_ms: u64,
    min_relevance: f64,
}

fn parse_args() -> Result<Options, String> {
    let mut o = Options {
        port: 8011,
        fail_every: 0,
        failure: Failure::Status500,
        hang_ms: 60_000,
        min_relevance: 0.05,
    };
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < args.len() {
        let value = args
            .get(i + 1)
            .ok_or(format!("{} needs a value", args[i]))?;
        match args[i].as_str() {
            "--port" => o.port = value.parse().map_err(|e| format!("--port: {e}"))?,
            "--fail-every" => {
                o.fail_every = value.parse().map_err(|e| format!("--fail-every: {e}"))?
            }
            "--hang-ms" => o.hang_ms = value.parse().map_err(|e| format!("--hang-ms: {e}"))?,
            "--min-relevance" => {
                o.min_relevance = value.parse().map_err(|e| format!("--min-relevance: {e}"))?
            }
            "--failure" => {
                o.failure = match value.as_str() {
                    "500" => Failure::Status500,
                    "garbage" => Failure::Garbage,
                    "hang" => Failure::Hang,
                    "close" => Failure::Close,
                    other => {
                        return Err(format!(
                            "--failure {other}: expected 500, garbage, hang or close"
                        ));
                    }
                }
            }
            other => return Err(format!("unknown argument {other}")),
        }
        i += 2;
    }
    Ok(o)
}

fn main() {
    let options = match parse_args() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("scripted_vlm: {e}");
            std::process::exit(2);
        }
    };
    let listener = match TcpListener::bind(("127.0.0.1", options.port)) {
        Ok(l) => l,
        Err(e) => {
            eprintln!(
                "scripted_vlm: cannot listen on 127.0.0.1:{}: {e}",
                options.port
            );
            std::process::exit(1);
        }
    };
    println!(
        "scripted_vlm: listening on http://127.0.0.1:{}/v1",
        options.port
    );
    let mut distinct = 0u64;
    let mut failing: HashSet<u64> = HashSet::new();
    let mut seen: HashSet<u64> = HashSet::new();
    for (n, stream) in listener.incoming().enumerate() {
        let Ok(mut stream) = stream else { continue };
        let Some(LocalRequest { body, .. }) = read_request(&stream) else {
            continue;
        };
        let mut hasher = DefaultHasher::new();
        body.hash(&mut hasher);
        let key = hasher.finish();
        if seen.insert(key) {
            distinct += 1;
            if options.fail_every > 0 && distinct.is_multiple_of(options.fail_every) {
                failing.insert(key);
            }
        }
        let request: Value = serde_json::from_slice(&body).unwrap_or(Value::Null);
        let (kind, answer) = answer(&request, options.min_relevance);
        if failing.contains(&key) {
            println!("request {n}: {kind} -> injected {:?}", options.failure);
            match options.failure {
                Failure::Status500 => respond(&mut stream, 500, "{\"error\":\"injected\"}"),
                Failure::Garbage => respond(
                    &mut stream,
                    200,
                    &completion("I would rather not say.", 0, 0),
                ),
                Failure::Hang => {
                    std::thread::spawn(move || {
                        std::thread::sleep(Duration::from_millis(options.hang_ms));
                        drop(stream);
                    });
                }
                Failure::Close => drop(stream),
            }
        } else {
            println!("request {n}: {kind} -> {answer}");
            respond(&mut stream, 200, &completion(&answer, 0, 0));
        }
        let _ = std::io::stdout().flush();
    }
}

/// The call kind and the scripted answer for a request.
fn answer(request: &Value, min_relevance: f64) -> (&'static str, String) {
    let text: String = request["messages"][1]["content"]
        .as_array()
        .map(|parts| {
            parts
                .iter()
                .filter_map(|p| p["text"].as_str())
                .collect::<Vec<_>>()
                .join("")
        })
        .unwrap_or_default();
    let goal = text
        .lines()
        .find_map(|l| l.strip_prefix("Goal: "))
        .unwrap_or("")
        .to_lowercase();
    if text.contains("Key subgraph:") {
        let best = text
            .lines()
            .filter_map(|l| l.strip_prefix("- Object "))
            .filter(|l| l.contains("; relevant") && !l.contains("REJECTED"))
            .filter_map(|l| {
                let (id, rest) = l.split_once(':')?;
                let relevance: f64 = rest
                    .split(';')
                    .find_map(|f| f.trim().strip_prefix("relevance "))?
                    .parse()
                    .ok()?;
                Some((id.trim().parse::<u64>().ok()?, relevance))
            })
            .filter(|&(_, r)| r >= min_relevance)
            .max_by(|a, b| a.1.total_cmp(&b.1));
        let answer = match best {
            Some((id, r)) => {
                format!("Object {id} has the highest relevance ({r:.2}).\nAnswer: Object {id}")
            }
            None => "Nothing listed is relevant enough.\nAnswer: Explore".into(),
        };
        ("decision", answer)
    } else if text.contains("Candidate: ") {
        let category = text
            .lines()
            .find_map(|l| {
                l.split_once("(category ")
                    .map(|(_, c)| c.trim_end_matches(')').to_owned())
            })
            .and_then(|c| c.split(')').next().map(str::to_lowercase))
            .unwrap_or_default();
        let yes = !category.is_empty() && category.split_whitespace().any(|w| goal.contains(w));
        let answer = if yes {
            "The candidate's category matches the goal.\nAnswer: Yes"
        } else {
            "The candidate's category does not match the goal.\nAnswer: No-Confirmed"
        };
        ("verification", answer.into())
    } else if text.contains("Mapped objects") {
        ("selection", "Answer: None".into())
    } else {
        ("unknown", "Answer: Explore".into())
    }
}
