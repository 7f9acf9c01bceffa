//! Structured facts for instance matching (language and image goals): which object, with
//! which colour and material, on what and next to what. MiniLM's cosine between "the
//! white mug" and "the red mug" is about 0.9, so a text embedding alone cannot tell two
//! instances of a category apart; the facts can. A goal's facts come from its words (a
//! description) or from the detector's view of its picture; a node's from its label, the
//! attributes its detections carried, and its edges in the scene graph.
//!
//! The match is the category similarity scaled down by each disagreement: a named
//! attribute of the same kind that the node contradicts, a named support or neighbour
//! the node's graph context contradicts. Unknowns cost little: the graph may simply not
//! have seen the table under the mug yet.

use cgfm_core::detection::Detection;
use cgfm_core::graph::{NodeId, SceneGraph, SpatialRelation};

use crate::goal::{GoalSpec, image_goal_centre};

/// Colour words an attribute detector reports.
pub const COLOURS: &[&str] = &[
    "red",
    "orange",
    "yellow",
    "green",
    "olive",
    "blue",
    "navy",
    "teal",
    "turquoise",
    "purple",
    "violet",
    "pink",
    "brown",
    "tan",
    "beige",
    "cream",
    "black",
    "white",
    "grey",
    "gray",
    "silver",
    "gold",
];

/// Material words an attribute detector reports.
pub const MATERIALS: &[&str] = &[
    "wooden",
    "wood",
    "metal",
    "metallic",
    "steel",
    "glass",
    "plastic",
    "ceramic",
    "porcelain",
    "fabric",
    "leather",
    "marble",
    "stone",
    "wicker",
    "rattan",
    "velvet",
];

/// Size words.
pub const SIZES: &[&str] = &["small", "large", "big", "tiny", "tall", "short", "long"];

/// Kinds of attribute that exclude each other within a kind (a mug is not red and white
/// in a detector's eyes; it is ceramic or glass).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AttributeKind {
    Colour,
    Material,
    Size,
}

/// The kind of an attribute word, if it is one.
pub fn attribute_kind(word: &str) -> Option<AttributeKind> {
    let w = word.to_ascii_lowercase();
    if COLOURS.contains(&w.as_str()) {
        Some(AttributeKind::Colour)
    } else if MATERIALS.contains(&w.as_str()) {
        Some(AttributeKind::Material)
    } else if SIZES.contains(&w.as_str()) {
        Some(AttributeKind::Size)
    } else {
        None
    }
}

/// What a goal says about the instance meant.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GoalFacts {
    /// The object's category words ("side table").
    pub category: String,
    /// Attribute words named for it.
    pub attributes: Vec<String>,
    /// What it stands on ("on the counter").
    pub support: Option<String>,
    /// What is next to it ("next to the sink"; an image's other objects).
    pub near: Vec<String>,
}

/// Relation phrases of a description, longest first.
const RELATIONS: &[(&str, Relation)] = &[
    (" next to the ", Relation::Near),
    (" next to a ", Relation::Near),
    (" beside the ", Relation::Near),
    (" near the ", Relation::Near),
    (" by the ", Relation::Near),
    (" on top of the ", Relation::Support),
    (" on the ", Relation::Support),
    (" on a ", Relation::Support),
    (" in the ", Relation::Room),
    (" with ", Relation::Near),
];

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Relation {
    Support,
    Near,
    Room,
}

impl GoalFacts {
    /// Facts from a description such as "the teal ceramic vase on the side table next
    /// to the sofa in the living room" (rooms are not graph nodes and are dropped).
    pub fn from_description(description: &str) -> Self {
        let text = format!(
            " {} ",
            description
                .to_ascii_lowercase()
                .replace([',', '.', ';'], " ")
                .split_whitespace()
                .collect::<Vec<_>>()
                .join(" ")
        );
        // Split at every relation phrase, in order of appearance.
        let mut cuts: Vec<(usize, usize, Relation)> = Vec::new();
        let mut from = 0;
        while from < text.len() {
            let next = RELATIONS
                .iter()
                .filter_map(|(p, r)| text[from..].find(p).map(|i| (from + i, p.len(), *r)))
                .min_by_key(|&(i, len, _)| (i, usize::MAX - len));
            match next {
                Some((i, len, r)) => {
                    cuts.push((i, len, r));
                    from = i + len;
                }
                None => break,
            }
        }
        let head_end = cuts.first().map_or(text.len(), |c| c.0);
        let mut facts = GoalFacts::default();
        let mut category_words = Vec::new();
        for word in text[..head_end].split_whitespace() {
            if matches!(word, "the" | "a" | "an" | "find" | "go" | "to") {
                continue;
            }
            if attribute_kind(word).is_some() {
                facts.attributes.push(word.to_owned());
            } else {
                category_words.push(word);
            }
        }
        facts.category = category_words.join(" ");
        for (k, &(start, len, relation)) in cuts.iter().enumerate() {
            let end = cuts.get(k + 1).map_or(text.len(), |c| c.0);
            let object: Vec<&str> = text[start + len..end]
                .split_whitespace()
                .filter(|w| !matches!(*w, "the" | "a" | "an") && attribute_kind(w).is_none())
                .collect();
            if object.is_empty() {
                continue;
            }
            let object = object.join(" ");
            match relation {
                Relation::Support if facts.support.is_none() => facts.support = Some(object),
                Relation::Near | Relation::Support => facts.near.push(object),
                Relation::Room => {}
            }
        }
        facts
    }
}

/// The facts of a language or image goal (`None` for a category goal, or an image in
/// which the detector saw nothing). An image's other objects count as neighbours.
/// With `image_support`, an image goal's support is the object it stands on in the
/// picture ([`image_support`]).
pub fn goal_facts(goal: &GoalSpec, image_support: bool) -> Option<GoalFacts> {
    match goal {
        GoalSpec::Category { .. } => None,
        GoalSpec::Language { description } => Some(GoalFacts::from_description(description)),
        GoalSpec::Image {
            detections,
            width_px,
            height_px,
        } => {
            let (centre, context) = image_goal_centre(detections, *width_px, *height_px)?;
            Some(GoalFacts {
                category: centre.category.clone(),
                attributes: centre.attributes.clone(),
                support: image_support
                    .then(|| image_support_of(centre, detections))
                    .flatten(),
                near: context,
            })
        }
    }
}

/// What the goal object stands on in its picture: of the other categories' boxes that
/// are larger than the goal's, reach across its centre column and span the height of its
/// bottom edge, the smallest (a laptop's bed, a mug's table).
pub fn image_support_of(goal: &Detection, detections: &[Detection]) -> Option<String> {
    let [gx0, _, gx1, gy1] = goal.view.bbox_px;
    let area =
        |b: [u32; 4]| u64::from(b[2].saturating_sub(b[0])) * u64::from(b[3].saturating_sub(b[1]));
    let column = (gx0 + gx1) / 2;
    detections
        .iter()
        .filter(|d| d.category != goal.category)
        .filter(|d| {
            let [x0, y0, x1, y1] = d.view.bbox_px;
            area(d.view.bbox_px) > area(goal.view.bbox_px)
                && x0 <= column
                && column < x1
                && y0 < gy1
                && gy1 <= y1
        })
        .min_by_key(|d| area(d.view.bbox_px))
        .map(|d| d.category.clone())
}

/// What the graph says about one node.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NodeFacts {
    pub category: String,
    pub attributes: Vec<String>,
    /// Categories of the nodes it stands on or in.
    pub supports: Vec<String>,
    /// Categories of the other nodes it has an edge with.
    pub near: Vec<String>,
}

impl NodeFacts {
    /// The node's facts with `category` and `attributes` (a node's own, or one
    /// detection's) and the node's edges; with `touching_only`, plain co-visibility
    /// (`Near`) edges do not count as neighbours, only objects next to it, on it or in it.
    pub fn of(
        graph: &SceneGraph,
        node: NodeId,
        category: &str,
        attributes: &[String],
        touching_only: bool,
    ) -> Self {
        let mut facts = NodeFacts {
            category: category.to_owned(),
            attributes: attributes.to_vec(),
            ..NodeFacts::default()
        };
        for edge in graph.edges() {
            let (other, is_source) = if edge.source == node {
                (edge.target, true)
            } else if edge.target == node {
                (edge.source, false)
            } else {
                continue;
            };
            let Some(other) = graph.node(other) else {
                continue;
            };
            if other.category == category
                || (touching_only && edge.relation == SpatialRelation::Near)
            {
                continue;
            }
            let list = match (edge.relation, is_source) {
                (SpatialRelation::On | SpatialRelation::In, true) => &mut facts.supports,
                _ => &mut facts.near,
            };
            if !list.contains(&other.category) {
                list.push(other.category.clone());
            }
        }
        facts.supports.sort();
        facts.near.sort();
        facts
    }
}

/// How much each disagreement scales the match.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FactWeights {
    /// A named attribute contradicted by the node's attribute of the same kind.
    pub attribute_conflict: f32,
    /// A named attribute the node has no word of that kind for.
    pub attribute_unknown: f32,
    /// A named support the node stands on something else than.
    pub support_conflict: f32,
    /// A named support while the node's support is not known.
    pub support_unknown: f32,
    /// Named neighbours none of which is among the node's neighbours.
    pub near_conflict: f32,
    /// Named neighbours while the node has none.
    pub near_unknown: f32,
    /// With some named neighbours among the node's, each named one that is not (an
    /// image's context names several; another instance in another room may share one).
    pub near_missing: f32,
    /// Two category phrases name the same thing at this similarity or above.
    pub same_category_similarity: f32,
    /// Image goals are matched by facts too (else by the text embedding in context).
    pub for_image_goals: bool,
    /// An image goal's support is the object it stands on in the picture (else none).
    pub image_support: bool,
    /// Neighbours are only the objects next to, on or in a node, not everything seen
    /// near it (see [`NodeFacts::of`]).
    pub touching_only: bool,
}

impl Default for FactWeights {
    fn default() -> Self {
        Self {
            attribute_conflict: 0.7,
            attribute_unknown: 0.97,
            support_conflict: 0.85,
            support_unknown: 0.97,
            near_conflict: 0.9,
            near_unknown: 0.98,
            near_missing: 1.0,
            same_category_similarity: 0.8,
            for_image_goals: true,
            image_support: false,
            touching_only: false,
        }
    }
}

/// The match of a node's facts to a goal's, given how similar two category phrases are
/// (`similar(a, b)` in [0, 1], e.g. a cached text-embedding cosine).
pub fn fact_match(
    goal: &GoalFacts,
    node: &NodeFacts,
    weights: &FactWeights,
    similar: &mut dyn FnMut(&str, &str) -> f32,
) -> f32 {
    let mut score = if goal.category.is_empty() {
        1.0
    } else {
        similar(&goal.category, &node.category).clamp(0.0, 1.0)
    };
    for attribute in &goal.attributes {
        let Some(kind) = attribute_kind(attribute) else {
            continue;
        };
        let same_kind: Vec<&String> = node
            .attributes
            .iter()
            .filter(|a| attribute_kind(a) == Some(kind))
            .collect();
        if same_kind.iter().any(|a| a.eq_ignore_ascii_case(attribute)) {
            continue;
        }
        score *= if same_kind.is_empty() {
            weights.attribute_unknown
        } else {
            weights.attribute_conflict
        };
    }
    let matches_any =
        |named: &str, present: &[String], similar: &mut dyn FnMut(&str, &str) -> f32| {
            present
                .iter()
                .any(|p| similar(named, p) >= weights.same_category_similarity)
        };
    if let Some(support) = &goal.support {
        score *= if node.supports.is_empty() {
            weights.support_unknown
        } else if matches_any(support, &node.supports, similar) {
            1.0
        } else {
            weights.support_conflict
        };
    }
    if !goal.near.is_empty() {
        let missing = goal
            .near
            .iter()
            .filter(|n| !matches_any(n, &node.near, similar))
            .count();
        score *= if node.near.is_empty() {
            weights.near_unknown
        } else if missing == goal.near.len() {
            weights.near_conflict
        } else {
            weights.near_missing.powi(missing as i32)
        };
    }
    score
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exact(a: &str, b: &str) -> f32 {
        if a == b { 1.0 } else { 0.3 }
    }

    #[test]
    fn an_image_goal_stands_on_the_smallest_larger_box_under_it() {
        let at = |category: &str, bbox_px: [u32; 4]| Detection {
            view: cgfm_core::detection::ObservationView {
                bbox_px,
                ..cgfm_core::synthetic::box_detection(category, [0.0; 3], [0.1; 3]).view
            },
            ..cgfm_core::synthetic::box_detection(category, [0.0; 3], [0.1; 3])
        };
        let mug = at("mug", [146, 150, 176, 190]);
        let pictured = vec![
            at("rug", [0, 195, 320, 240]),
            at("table", [20, 170, 300, 240]),
            at("lamp", [200, 20, 260, 120]),
            at("coaster", [150, 185, 172, 192]),
            mug.clone(),
        ];
        // The rug does not span the mug's bottom edge; the table does and is smaller than
        // the room-wide one; the lamp is beside it; the coaster is smaller than the mug.
        let (rug, table) = (pictured[0].clone(), pictured[1].clone());
        assert_eq!(image_support_of(&mug, &pictured).as_deref(), Some("table"));
        assert_eq!(image_support_of(&mug, &[rug, mug.clone()]), None);
        let wall_to_wall = at("counter", [0, 120, 320, 240]);
        assert_eq!(
            image_support_of(&mug, &[wall_to_wall, table]).as_deref(),
            Some("table")
        );
    }

    #[test]
    fn descriptions_split_into_object_attributes_and_relations() {
        let f = GoalFacts::from_description(
            "the teal ceramic vase on the side table next to the sofa in the living room",
        );
        assert_eq!(f.category, "vase");
        assert_eq!(f.attributes, vec!["teal", "ceramic"]);
        assert_eq!(f.support.as_deref(), Some("side table"));
        assert_eq!(f.near, vec!["sofa"]);
        let f = GoalFacts::from_description("The small tan fabric teddy bear.");
        assert_eq!(f.category, "teddy bear");
        assert_eq!(f.attributes, vec!["small", "tan", "fabric"]);
        assert!(f.support.is_none() && f.near.is_empty());
    }

    #[test]
    fn a_contradicted_colour_costs_more_than_an_unknown_one() {
        let goal = GoalFacts::from_description("the red mug on the counter");
        let node = |attributes: &[&str], supports: &[&str]| NodeFacts {
            category: "mug".into(),
            attributes: attributes.iter().map(|s| s.to_string()).collect(),
            supports: supports.iter().map(|s| s.to_string()).collect(),
            near: Vec::new(),
        };
        let w = FactWeights::default();
        let score = |n: &NodeFacts| fact_match(&goal, n, &w, &mut exact);
        let right = score(&node(&["red", "ceramic"], &["counter"]));
        let unknown = score(&node(&[], &[]));
        let white = score(&node(&["white", "ceramic"], &["counter"]));
        let elsewhere = score(&node(&["red"], &["dining table"]));
        assert_eq!(right, 1.0);
        assert!(unknown > 0.9 && unknown < 1.0, "{unknown}");
        assert!(white < 0.75, "{white}");
        assert!(elsewhere < 0.9 && elsewhere > white, "{elsewhere}");
        let other_category = NodeFacts {
            category: "bowl".into(),
            ..node(&["red"], &["counter"])
        };
        assert!(score(&other_category) < 0.5);
    }

    #[test]
    fn each_missing_neighbour_counts_once_others_match() {
        // An image of a bed with a teddy bear, a nightstand and a laptop beside it.
        let goal = GoalFacts {
            category: "bed".into(),
            near: vec!["teddy bear".into(), "nightstand".into(), "laptop".into()],
            ..GoalFacts::default()
        };
        let node = |near: &[&str]| NodeFacts {
            category: "bed".into(),
            near: near.iter().map(|s| s.to_string()).collect(),
            ..NodeFacts::default()
        };
        let w = FactWeights {
            near_missing: 0.9,
            ..FactWeights::default()
        };
        let score = |n: &NodeFacts| fact_match(&goal, n, &w, &mut exact);
        let all = score(&node(&["laptop", "nightstand", "teddy bear"]));
        let one = score(&node(&["nightstand", "lamp"]));
        let none = score(&node(&["lamp"]));
        assert_eq!(all, 1.0);
        assert!((one - 0.81).abs() < 1e-6, "two of three missing: {one}");
        assert!((none - w.near_conflict).abs() < 1e-6, "{none}");
        // Off (the default): one shared neighbour is a full match, as before.
        let off = fact_match(
            &goal,
            &node(&["nightstand"]),
            &FactWeights::default(),
            &mut exact,
        );
        assert_eq!(off, 1.0);
    }

    #[test]
    fn touching_neighbours_leave_out_objects_merely_seen_nearby() {
        use cgfm_core::graph::GraphConfig;
        use cgfm_core::synthetic::box_detection as detection;
        let mut graph = SceneGraph::new();
        let report = graph.integrate(
            &GraphConfig::default(),
            1,
            &[
                detection("table", [3.0, 3.0, 0.375], [1.0, 0.6, 0.75]),
                detection("mug", [3.0, 3.0, 0.8], [0.09, 0.09, 0.11]),
                detection("sofa", [4.6, 3.0, 0.4], [0.9, 2.0, 0.8]),
            ],
        );
        let table = report.assigned[0];
        let all = NodeFacts::of(&graph, table, "table", &[], false);
        let touching = NodeFacts::of(&graph, table, "table", &[], true);
        assert_eq!(
            all.near,
            ["mug", "sofa"],
            "{:?}",
            graph.edges().collect::<Vec<_>>()
        );
        assert_eq!(touching.near, ["mug"]);
    }
}
