//! Goals and their features (paper §II-A; docs/agent.md): what the agent is asked to
//! find, the text it embeds for it, and the background baseline b(q) subtracted from
//! relevance. Image goals are seen through the same detector as the agent's frames: the
//! goal feature is built from the central object of the goal image plus its context.

use cgfm_core::detection::Detection;
use cgfm_embed::{Embed, EmbedError, cosine_similarity, l2_normalize};
use serde::{Deserialize, Serialize};

/// The three goal modalities of GOAT-Bench.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Modality {
    Category,
    Language,
    Image,
}

impl Modality {
    pub const ALL: [Modality; 3] = [Modality::Category, Modality::Language, Modality::Image];

    pub fn name(self) -> &'static str {
        match self {
            Modality::Category => "category",
            Modality::Language => "language",
            Modality::Image => "image",
        }
    }
}

/// A subtask's goal as the agent receives it (never the target's identity).
#[derive(Clone, Debug, PartialEq)]
pub enum GoalSpec {
    /// "Find a mug": any instance counts.
    Category { category: String },
    /// "The red mug on the counter next to the sink".
    Language { description: String },
    /// A reference picture, already run through the detector: what it shows.
    Image {
        detections: Vec<Detection>,
        width_px: u32,
        height_px: u32,
    },
}

impl GoalSpec {
    pub fn modality(&self) -> Modality {
        match self {
            GoalSpec::Category { .. } => Modality::Category,
            GoalSpec::Language { .. } => Modality::Language,
            GoalSpec::Image { .. } => Modality::Image,
        }
    }

    /// A one-line human summary, for logs and reports.
    pub fn summary(&self) -> String {
        match self {
            GoalSpec::Category { category } => format!("category: {category}"),
            GoalSpec::Language { description } => format!("language: {description}"),
            GoalSpec::Image {
                detections,
                width_px,
                height_px,
            } => match image_goal_parts(detections, *width_px, *height_px) {
                Some((centre, context)) if context.is_empty() => format!("image: {centre}"),
                Some((centre, context)) => {
                    format!("image: {centre} (with {})", context.join(", "))
                }
                None => "image: nothing recognisable".to_owned(),
            },
        }
    }
}

/// The goal feature q and its background baseline b(q).
#[derive(Clone, Debug, PartialEq)]
pub struct GoalFeature {
    pub feature: Vec<f32>,
    pub baseline: f32,
    /// The text that was embedded for the central part of the goal.
    pub text: String,
    /// Embeddings of [`ROOM_WORDS`], for the field's room-context relevance.
    pub rooms: Vec<Vec<f32>>,
}

/// Room kinds the field's room-context relevance compares goals and nodes through
/// (`cgfm_core::field::RoomContext`): the common region types of indoor scene datasets
/// (Matterport3D's region labels), not the simulator's list.
pub const ROOM_WORDS: [&str; 12] = [
    "kitchen",
    "bathroom",
    "bedroom",
    "living room",
    "dining room",
    "office",
    "hallway",
    "laundry room",
    "closet",
    "garage",
    "entryway",
    "tv room",
];

/// Words that describe "anything indoors". Their mean similarity to a goal is about the
/// mean over every object category (MiniLM puts any two indoor words near 0.3), so as
/// b(q) it leaves half of all objects relevant; kept for comparison
/// ([`generic_words_baseline`]).
pub const GENERIC_INDOOR_WORDS: [&str; 10] = [
    "an object",
    "a thing",
    "something",
    "an item",
    "stuff",
    "a room",
    "a wall",
    "the floor",
    "a house",
    "a place",
];

/// A generic vocabulary of indoor object categories (the kind an open-vocabulary
/// detector is prompted with; not the simulator's list). b(q) is a high quantile of the
/// goal's similarity to these words: only objects closer to the goal than nearly all
/// indoor categories are relevant (docs/design.md: b(q) as a quantile over a vocabulary).
pub const INDOOR_OBJECT_WORDS: [&str; 50] = [
    "chair",
    "sofa",
    "bed",
    "table",
    "desk",
    "cabinet",
    "shelf",
    "lamp",
    "television",
    "toilet",
    "sink",
    "bathtub",
    "shower",
    "mirror",
    "plant",
    "picture",
    "clock",
    "book",
    "bottle",
    "cup",
    "bowl",
    "plate",
    "pot",
    "pan",
    "oven",
    "microwave",
    "refrigerator",
    "stove",
    "dishwasher",
    "washing machine",
    "towel",
    "pillow",
    "blanket",
    "curtain",
    "rug",
    "door",
    "window",
    "stool",
    "bench",
    "box",
    "basket",
    "bag",
    "shoe",
    "computer",
    "keyboard",
    "phone",
    "speaker",
    "fan",
    "vase",
    "toy",
];

/// The quantile of the goal's similarity over [`INDOOR_OBJECT_WORDS`] used as b(q).
pub const BASELINE_QUANTILE: f32 = 0.75;

/// Weight of the central object against its context in an image-goal feature.
pub const IMAGE_CENTRE_WEIGHT: f32 = 0.8;

/// The words a detection is described by: attributes, then category ("red ceramic mug").
pub fn detection_text(category: &str, attributes: &[String]) -> String {
    let mut words: Vec<&str> = attributes
        .iter()
        .map(String::as_str)
        .filter(|w| !w.is_empty())
        .collect();
    words.push(category);
    words.join(" ")
}

/// The goal object of a goal image and up to three context objects, by text (see
/// [`image_goal_centre`]).
pub fn image_goal_parts(
    detections: &[Detection],
    width_px: u32,
    height_px: u32,
) -> Option<(String, Vec<String>)> {
    let (centre, context) = image_goal_centre(detections, width_px, height_px)?;
    Some((
        detection_text(&centre.category, &centre.attributes),
        context,
    ))
}

/// How sharply the goal object's box must sit on the image's centre column: its weight
/// falls by e for every 1/`GOAL_COLUMN_SHARPNESS` of the half width its box centre is off.
pub const GOAL_COLUMN_SHARPNESS: f64 = 40.0;

/// The goal detection of a goal image and up to three context categories (see
/// [`image_goal_parts`]).
///
/// GOAT's goal camera stands on a viewpoint of the instance and faces its centre, so the
/// instance's box is centred on the image's middle column, wherever it lies in height.
/// The goal is the detection whose box centre is nearest that column (score breaks
/// near-ties; a box that does not cross the column counts a hundredth). Ranking by area
/// instead picks the furniture under a small goal — the bed under the laptop, the counter
/// under the bottle — which is what the picture shows most of, not what it was taken of.
/// The context is the other categories by salience (score × area × closeness to the
/// image centre), most salient first.
pub fn image_goal_centre(
    detections: &[Detection],
    width_px: u32,
    height_px: u32,
) -> Option<(&Detection, Vec<String>)> {
    let (cx, cy) = (f64::from(width_px) / 2.0, f64::from(height_px) / 2.0);
    let half_diagonal = (cx * cx + cy * cy).sqrt().max(1.0);
    let salience = |d: &Detection| {
        let [x0, y0, x1, y1] = d.view.bbox_px;
        let area = f64::from(x1.saturating_sub(x0)) * f64::from(y1.saturating_sub(y0));
        let (bx, by) = (f64::from(x0 + x1) / 2.0, f64::from(y0 + y1) / 2.0);
        let off_centre = ((bx - cx).powi(2) + (by - cy).powi(2)).sqrt() / half_diagonal;
        f64::from(d.score.max(0.0)) * area * (1.0 - off_centre).max(0.05)
    };
    let on_column = |d: &Detection| {
        let [x0, _, x1, _] = d.view.bbox_px;
        let off = (f64::from(x0 + x1) / 2.0 - cx).abs() / cx.max(1.0);
        let crosses = f64::from(x0) <= cx && cx < f64::from(x1);
        f64::from(d.score.max(0.0))
            * (-GOAL_COLUMN_SHARPNESS * off).exp()
            * if crosses { 1.0 } else { 0.01 }
    };
    // Ties broken by input order for determinism.
    let best = |weight: &dyn Fn(&Detection) -> f64| {
        let mut ranked: Vec<(f64, usize)> = detections
            .iter()
            .enumerate()
            .map(|(i, d)| (weight(d), i))
            .collect();
        ranked.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        ranked
    };
    let &(_, centre_index) = best(&on_column).first()?;
    let centre = &detections[centre_index];
    let mut context: Vec<String> = Vec::new();
    for (_, i) in best(&salience) {
        let category = &detections[i].category;
        if i != centre_index && category != &centre.category && !context.contains(category) {
            context.push(category.clone());
        }
        if context.len() == 3 {
            break;
        }
    }
    Some((centre, context))
}

/// b(q): the [`BASELINE_QUANTILE`] quantile of the cosine similarity of `feature` to
/// [`INDOOR_OBJECT_WORDS`] (linear interpolation between order statistics).
pub fn background_baseline(embedder: &dyn Embed, feature: &[f32]) -> Result<f32, EmbedError> {
    let vocabulary = embedder.embed_batch(&INDOOR_OBJECT_WORDS)?;
    let similarities: Vec<f32> = vocabulary
        .iter()
        .map(|v| cosine_similarity(feature, v))
        .collect();
    Ok(quantile(similarities, BASELINE_QUANTILE))
}

/// The old b(q): mean cosine similarity of `feature` to [`GENERIC_INDOOR_WORDS`].
pub fn generic_words_baseline(embedder: &dyn Embed, feature: &[f32]) -> Result<f32, EmbedError> {
    let generic = embedder.embed_batch(&GENERIC_INDOOR_WORDS)?;
    let total: f32 = generic.iter().map(|g| cosine_similarity(feature, g)).sum();
    Ok(total / generic.len() as f32)
}

/// The `q`-quantile (0..=1) of `values`, interpolating linearly; 0 for no values.
pub fn quantile(mut values: Vec<f32>, q: f32) -> f32 {
    values.retain(|v| v.is_finite());
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f32::total_cmp);
    let position = q.clamp(0.0, 1.0) * (values.len() - 1) as f32;
    let below = position.floor() as usize;
    let above = (below + 1).min(values.len() - 1);
    let t = position - below as f32;
    values[below] + t * (values[above] - values[below])
}

/// The embedding of a central object's text blended with the categories around it
/// (`IMAGE_CENTRE_WEIGHT` for the centre, the rest shared by the context), unit length.
/// Image goals and the graph nodes compared with them are both described this way.
pub fn centre_context_feature(
    embedder: &dyn Embed,
    centre: &str,
    context: &[String],
) -> Result<Vec<f32>, EmbedError> {
    let mut feature = embedder.embed(centre)?;
    if context.is_empty() {
        return Ok(feature);
    }
    let context_refs: Vec<&str> = context.iter().map(String::as_str).collect();
    let context_features = embedder.embed_batch(&context_refs)?;
    let context_weight = (1.0 - IMAGE_CENTRE_WEIGHT) / context_features.len() as f32;
    for x in feature.iter_mut() {
        *x *= IMAGE_CENTRE_WEIGHT;
    }
    for c in &context_features {
        for (x, &y) in feature.iter_mut().zip(c) {
            *x += context_weight * y;
        }
    }
    l2_normalize(&mut feature);
    Ok(feature)
}

/// Embeds a goal: the category or description as text; an image goal as the central
/// object's text blended with its context (`IMAGE_CENTRE_WEIGHT`). `None` for an image
/// in which the detector saw nothing.
pub fn goal_feature(
    embedder: &dyn Embed,
    goal: &GoalSpec,
) -> Result<Option<GoalFeature>, EmbedError> {
    let (feature, text) = match goal {
        GoalSpec::Category { category } => (embedder.embed(category)?, category.clone()),
        GoalSpec::Language { description } => (embedder.embed(description)?, description.clone()),
        GoalSpec::Image {
            detections,
            width_px,
            height_px,
        } => {
            let Some((centre, context)) = image_goal_parts(detections, *width_px, *height_px)
            else {
                return Ok(None);
            };
            (centre_context_feature(embedder, &centre, &context)?, centre)
        }
    };
    let baseline = background_baseline(embedder, &feature)?;
    let rooms = embedder.embed_batch(&ROOM_WORDS)?;
    Ok(Some(GoalFeature {
        feature,
        baseline,
        text,
        rooms,
    }))
}

#[cfg(test)]
mod tests {
    use cgfm_core::detection::ObservationView;
    use nalgebra::{Isometry3, Point3, Vector3};

    use super::*;

    fn detection(category: &str, bbox_px: [u32; 4], score: f32) -> Detection {
        Detection {
            category: category.into(),
            attributes: vec!["red".into()],
            score,
            centroid_world: Point3::origin(),
            extent_world_m: Vector3::new(0.1, 0.1, 0.1),
            feature: Vec::new(),
            view: ObservationView {
                frame_seq: 0,
                t_world_camera: Isometry3::identity(),
                bbox_px,
                quality: 1.0,
                crop: None,
            },
        }
    }

    #[test]
    fn image_goal_is_the_object_on_the_centre_column_not_the_largest() {
        // A mug on a table, pictured from the mug's viewpoint: the camera faces the mug,
        // so its box is centred on column 160; the table under it fills more of the frame
        // but its box, cut by the frame's left edge, is centred at 110.
        let detections = vec![
            detection("chair", [0, 0, 60, 60], 0.9),
            detection("table", [0, 130, 220, 240], 0.95),
            detection("mug", [146, 150, 176, 190], 0.8),
            detection("chair", [260, 0, 320, 50], 0.9),
        ];
        let (centre, context) = image_goal_parts(&detections, 320, 240).expect("parts");
        assert_eq!(centre, "red mug");
        assert_eq!(context, vec!["table".to_owned(), "chair".to_owned()]);
        // A box beside the column loses to one across it, even with a far higher score.
        let beside = vec![
            detection("lamp", [136, 20, 158, 80], 1.0),
            detection("sofa", [150, 120, 210, 240], 0.3),
        ];
        let (centre, _) = image_goal_parts(&beside, 320, 240).expect("parts");
        assert_eq!(centre, "red sofa");
        assert!(image_goal_parts(&[], 320, 240).is_none());
    }

    #[test]
    fn quantile_interpolates_between_order_statistics() {
        let v = vec![0.4, 0.1, 0.3, 0.2, 0.5];
        assert_eq!(quantile(v.clone(), 0.0), 0.1);
        assert_eq!(quantile(v.clone(), 1.0), 0.5);
        assert!((quantile(v.clone(), 0.5) - 0.3).abs() < 1e-6);
        assert!((quantile(v.clone(), 0.9) - 0.46).abs() < 1e-6);
        assert_eq!(quantile(vec![f32::NAN, 0.2], 0.9), 0.2);
        assert_eq!(quantile(Vec::new(), 0.9), 0.0);
    }

    #[test]
    fn detection_text_puts_attributes_first() {
        assert_eq!(
            detection_text("mug", &["red".into(), "ceramic".into()]),
            "red ceramic mug"
        );
        assert_eq!(detection_text("sofa", &[]), "sofa");
    }
}
