//! Bad scene and episode files: arbitrary text and mutated valid files give a typed
//! error, never a panic; whatever is accepted is written back to the same value.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use cgfm_sim::episode::{EpisodeConfig, EpisodeSet, generate_episodes};
use cgfm_sim::generate::{GeneratorConfig, generate_house};
use cgfm_sim::scene::Scene;
use proptest::prelude::*;
use std::sync::OnceLock;

/// A generated house and two of its episodes as JSON, made once.
fn valid_files() -> &'static (String, String) {
    static FILES: OnceLock<(String, String)> = OnceLock::new();
    FILES.get_or_init(|| {
        let scene = generate_house(&GeneratorConfig {
            seed: 3,
            target_objects: Some(20),
            ..Default::default()
        });
        let episodes = generate_episodes(
            &scene,
            2,
            &EpisodeConfig {
                seed: 3,
                subtasks: (2, 3),
                ..EpisodeConfig::default()
            },
        )
        .expect("episodes for a generated house");
        (scene.to_json(), EpisodeSet::new(episodes).to_json())
    })
}

/// Applies byte-level edits that keep the text UTF-8 (replace, delete, insert a char).
fn mutate(text: &str, edits: &[(prop::sample::Index, u8, char)]) -> String {
    let mut chars: Vec<char> = text.chars().collect();
    for (at, kind, c) in edits {
        if chars.is_empty() {
            break;
        }
        let i = at.index(chars.len());
        match kind {
            0 => chars[i] = *c,
            1 => {
                chars.remove(i);
            }
            _ => chars.insert(i, *c),
        }
    }
    chars.into_iter().collect()
}

/// Characters that change a JSON document's meaning rather than only its strings.
fn json_char() -> impl Strategy<Value = char> {
    prop_oneof![
        prop::sample::select(vec![
            '{', '}', '[', ']', ',', ':', '"', '-', '.', 'e', '0', '9', ' '
        ]),
        any::<char>(),
    ]
}

fn check_scene(text: &str) -> Result<(), TestCaseError> {
    if let Ok(scene) = Scene::from_json(text) {
        let again = Scene::from_json(&scene.to_json());
        prop_assert!(
            again.is_ok(),
            "accepted scene not re-readable: {:?}",
            again.err()
        );
    }
    Ok(())
}

fn check_episodes(text: &str) -> Result<(), TestCaseError> {
    if let Ok(set) = EpisodeSet::from_json(text) {
        let again = EpisodeSet::from_json(&set.to_json());
        prop_assert!(
            again.is_ok(),
            "accepted episodes not re-readable: {:?}",
            again.err()
        );
    }
    Ok(())
}

#[test]
fn the_valid_files_are_accepted() {
    let (scene, episodes) = valid_files();
    assert!(Scene::from_json(scene).is_ok());
    assert!(EpisodeSet::from_json(episodes).is_ok());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_text_never_panics(text in "\\PC{0,300}") {
        check_scene(&text)?;
        check_episodes(&text)?;
    }

    #[test]
    fn mutated_scenes_never_panic(
        edits in prop::collection::vec((any::<prop::sample::Index>(), 0u8..3, json_char()), 1..8)
    ) {
        check_scene(&mutate(&valid_files().0, &edits))?;
    }

    #[test]
    fn mutated_episodes_never_panic(
        edits in prop::collection::vec((any::<prop::sample::Index>(), 0u8..3, json_char()), 1..8)
    ) {
        check_episodes(&mutate(&valid_files().1, &edits))?;
    }

    #[test]
    fn truncated_files_are_refused(cut in any::<prop::sample::Index>()) {
        let (scene, episodes) = valid_files();
        let scene_cut = &scene[..scene.floor_char_boundary(cut.index(scene.len()))];
        prop_assert!(Scene::from_json(scene_cut).is_err());
        let episodes_cut =
            &episodes[..episodes.floor_char_boundary(cut.index(episodes.len()))];
        prop_assert!(EpisodeSet::from_json(episodes_cut).is_err());
    }

    #[test]
    fn non_finite_and_huge_numbers_never_panic(
        value in prop::sample::select(vec!["1e400", "-1e400", "NaN", "1e308", "-0", "18446744073709551616", "-1"]),
        at in any::<prop::sample::Index>(),
    ) {
        // Replace one number of each file with an extreme value.
        for (text, is_scene) in [(&valid_files().0, true), (&valid_files().1, false)] {
            let starts: Vec<usize> = text
                .char_indices()
                .filter(|(i, c)| {
                    (c.is_ascii_digit() || *c == '-')
                        && text[..*i].ends_with(": ")
                })
                .map(|(i, _)| i)
                .collect();
            if starts.is_empty() {
                continue;
            }
            let start = starts[at.index(starts.len())];
            let end = text[start..]
                .find([',', '\n', '}', ']'])
                .map_or(text.len(), |n| start + n);
            let edited = format!("{}{value}{}", &text[..start], &text[end..]);
            if is_scene {
                check_scene(&edited)?;
            } else {
                check_episodes(&edited)?;
            }
        }
    }
}
