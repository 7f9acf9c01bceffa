//! Bad VLM replies: arbitrary text, mutated answers and arbitrary HTTP bodies give a typed
//! error (a counted fallback in the reasoner), never a panic; a clean answer embedded in
//! noise the parser documents as tolerated is still read.

use cgfm_core::graph::VerificationOutcome;
use cgfm_reason::client::parse_response;
use cgfm_reason::parse::{DecisionAnswer, parse_decision, parse_selection, parse_verification};
use proptest::prelude::*;

/// Every reply parser on the same text.
fn parse_all(text: &str) {
    let _ = parse_decision(text);
    let _ = parse_verification(text);
    let _ = parse_selection(text);
}

/// Answer-shaped fragments and noise, to reach deep parser branches more often than
/// uniformly random text would.
fn replyish() -> impl Strategy<Value = String> {
    prop::collection::vec(
        prop_oneof![
            Just("Answer:".to_owned()),
            Just("Decision:".to_owned()),
            Just("Verdict:".to_owned()),
            Just("<think>".to_owned()),
            Just("</think>".to_owned()),
            Just("```".to_owned()),
            Just("**".to_owned()),
            Just("\n".to_owned()),
            Just("Explore".to_owned()),
            Just("No".to_owned()),
            Just("Yes".to_owned()),
            Just("No-Uncertain".to_owned()),
            Just("No-Confirmed".to_owned()),
            Just("None".to_owned()),
            "Object -?[0-9]{1,25}",
            "Image -?[0-9]{1,25}(, [a-z]{0,6})?",
            "[0-9]{1,25}",
            "\\PC{0,12}",
        ],
        0..12,
    )
    .prop_map(|parts| parts.join(" "))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_text_never_panics(text in "\\PC{0,300}") {
        parse_all(&text);
    }

    #[test]
    fn answer_shaped_text_never_panics(text in replyish()) {
        parse_all(&text);
    }

    #[test]
    fn arbitrary_http_bodies_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
        let _ = parse_response(&bytes);
    }

    #[test]
    fn json_shaped_http_bodies_never_panic(
        content in prop_oneof![Just("null".to_owned()), Just("[]".to_owned()), Just("3".to_owned()), "\"\\PC{0,20}\""],
        tokens in prop_oneof![Just("null".to_owned()), Just("-1".to_owned()), Just("1e400".to_owned()), "[0-9]{1,25}"],
    ) {
        let body = format!(
            r#"{{"choices":[{{"message":{{"content":{content}}}}}],"usage":{{"prompt_tokens":{tokens},"completion_tokens":{tokens}}}}}"#
        );
        let _ = parse_response(body.as_bytes());
    }

    #[test]
    fn an_object_answer_survives_tolerated_noise(
        id in 0u64..1_000_000,
        prose in "[a-z ,.]{0,60}",
        think in "[a-z ]{0,40}",
    ) {
        let text = format!("<think>{think}</think>\n{prose}\n**Answer:** Object {id}");
        let parsed = parse_decision(&text).map(|p| p.answer);
        prop_assert_eq!(parsed, Ok(DecisionAnswer::Object(id)));
    }

    #[test]
    fn a_verdict_survives_tolerated_noise(prose in "[a-z ,.]{0,60}", confirmed in any::<bool>()) {
        let (word, outcome) = if confirmed {
            ("No-Confirmed", VerificationOutcome::NoConfirmed)
        } else {
            ("No-Uncertain", VerificationOutcome::NoUncertain)
        };
        let text = format!("{prose}\nVerdict: {word}");
        prop_assert_eq!(parse_verification(&text).map(|p| p.answer), Ok(outcome));
    }
}
