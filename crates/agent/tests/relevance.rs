//! Relevance with the background baseline subtracted, on real embeddings: an object
//! related to the goal keeps a positive s_i(q), an unrelated one is pushed to (or near)
//! zero, and s_i(q) is exactly max(0, sim − b(q)).

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

mod support;

use cgfm_agent::goal::{
    BASELINE_QUANTILE, GoalSpec, INDOOR_OBJECT_WORDS, generic_words_baseline, goal_feature,
};
use cgfm_core::detection::{Detection, ObservationView};
use cgfm_core::field::{GoalQuery, relevance};
use cgfm_core::graph::{GoalId, GraphConfig, SceneGraph};
use cgfm_embed::cosine_similarity;
use nalgebra::{Isometry3, Point3, Vector3};

fn detection(category: &str, x_m: f64, feature: Vec<f32>) -> Detection {
    Detection {
        category: category.into(),
        attributes: Vec::new(),
        score: 0.9,
        centroid_world: Point3::new(x_m, 0.0, 0.5),
        extent_world_m: Vector3::new(0.3, 0.3, 0.3),
        feature,
        view: ObservationView {
            frame_seq: 1,
            t_world_camera: Isometry3::identity(),
            bbox_px: [0, 0, 10, 10],
            quality: 1.0,
            crop: None,
        },
    }
}

#[test]
fn relevance_subtracts_the_background_baseline() {
    let embedder = support::embedder();
    let goal = goal_feature(
        &embedder,
        &GoalSpec::Category {
            category: "cup".into(),
        },
    )
    .expect("embed")
    .expect("feature");
    assert!(
        goal.baseline > 0.1 && goal.baseline < 0.6,
        "baseline {}",
        goal.baseline
    );
    let query = GoalQuery {
        goal: GoalId(0),
        feature: goal.feature.clone(),
        baseline: goal.baseline,
        rooms: goal.rooms.clone(),
    };

    let mut graph = SceneGraph::new();
    let mug = embedder.embed("mug").expect("mug");
    let bathtub = embedder.embed("bathtub").expect("bathtub");
    graph.integrate(
        &GraphConfig::default(),
        1,
        &[
            detection("mug", 0.0, mug.clone()),
            detection("bathtub", 5.0, bathtub.clone()),
        ],
    );
    let by_category = |c: &str| graph.nodes().find(|n| n.category == c).expect("node");
    let mug_relevance = relevance(by_category("mug"), &query);
    let bathtub_relevance = relevance(by_category("bathtub"), &query);

    let mug_sim = cosine_similarity(&mug, &goal.feature);
    let bathtub_sim = cosine_similarity(&bathtub, &goal.feature);
    assert!(
        bathtub_sim > 0.0,
        "raw similarity of unrelated words is positive ({bathtub_sim})"
    );
    assert!((mug_relevance - (mug_sim - goal.baseline).max(0.0)).abs() < 1e-5);
    assert!((bathtub_relevance - (bathtub_sim - goal.baseline).max(0.0)).abs() < 1e-5);
    assert!(mug_relevance > 0.2, "mug relevance {mug_relevance}");
    assert!(
        bathtub_relevance < 0.1,
        "bathtub relevance {bathtub_relevance}"
    );
    assert!(mug_relevance > 3.0 * bathtub_relevance.max(0.01));
}

/// The quantile baseline keeps the field selective: for every goal only the categories
/// closest to it (a quarter of the vocabulary at the 0.75-quantile) stay relevant, while
/// the mean over generic words (the old b(q)) left 40-60 % of all indoor categories
/// relevant.
#[test]
fn quantile_baseline_leaves_few_categories_relevant() {
    let embedder = support::embedder();
    let vocabulary = embedder
        .embed_batch(&INDOOR_OBJECT_WORDS)
        .expect("vocabulary");
    for goal_text in [
        "mug",
        "bed",
        "potted plant",
        "the red mug on the counter next to the sink",
    ] {
        let goal = goal_feature(
            &embedder,
            &GoalSpec::Language {
                description: goal_text.into(),
            },
        )
        .expect("embed")
        .expect("feature");
        let generic = generic_words_baseline(&embedder, &goal.feature).expect("generic");
        let relevant_share = |baseline: f32| {
            vocabulary
                .iter()
                .filter(|v| cosine_similarity(&goal.feature, v) > baseline)
                .count() as f32
                / vocabulary.len() as f32
        };
        let (quantile_share, generic_share) =
            (relevant_share(goal.baseline), relevant_share(generic));
        eprintln!(
            "{goal_text}: b(q) {:.3} leaves {quantile_share:.2} relevant; generic b {generic:.3} leaves {generic_share:.2}",
            goal.baseline
        );
        assert!(
            quantile_share <= 1.0 - BASELINE_QUANTILE + 0.02,
            "{goal_text}: {quantile_share} of the vocabulary above b(q) = {}",
            goal.baseline
        );
        assert!(
            generic_share >= quantile_share + 0.1 && generic > 0.0 && goal.baseline > generic,
            "{goal_text}: generic b = {generic} leaves {generic_share}, quantile b = {}",
            goal.baseline
        );
    }
}
