//! The decision maker behind a trait (paper §II-C2, §II-C4): given the goal, the
//! candidate nodes with their relevance and the decision memory, choose Object i or
//! Explore; after arriving at a candidate, verify it. [`RuleReasoner`] is the built-in,
//! network-free reasoner (docs/design.md, `reasoning`); a VLM reasoner implements the same trait later
//! and falls back to the rule reasoner when it fails.

use cgfm_core::detection::Detection;
use cgfm_core::graph::{NodeId, SceneGraph, VerificationOutcome};

use crate::goal::{GoalSpec, Modality};
use crate::memory::DecisionMemory;

/// A node of the key subgraph as a reasoner sees it.
#[derive(Clone, Debug, PartialEq)]
pub struct Candidate {
    pub node_id: NodeId,
    pub category: String,
    /// Attributes and category as words, e.g. "red ceramic mug".
    pub description: String,
    /// s_i(q): similarity above the background baseline, 0 when rejected for the goal.
    pub relevance: f32,
    /// Cosine similarity of the node to the goal as its modality compares them (0 when
    /// the relevance is 0: such a node is never chosen, so it is not embedded).
    pub similarity: f32,
    /// Finally rejected (No-Confirmed) for the current goal.
    pub rejected: bool,
    /// Geodesic distance from the robot in metres, `None` if not reachable now.
    pub distance_m: Option<f64>,
    /// Detections merged into the node so far (a spurious detection is seen once).
    pub observations: u32,
}

/// What the reasoner sees at one decision cycle.
#[derive(Clone, Copy, Debug)]
pub struct DecisionContext<'a> {
    pub cycle: u32,
    pub modality: Modality,
    pub goal_text: &'a str,
    pub candidates: &'a [Candidate],
    pub memory: &'a DecisionMemory,
    /// The scene graph (edges, observation images) for reasoners that read more than the
    /// candidates, e.g. the VLM's key subgraph (§II-C1). `None` if not available.
    pub graph: Option<&'a SceneGraph>,
    /// The goal in its modality (an image goal's detections carry its pixels).
    pub goal: Option<&'a GoalSpec>,
}

/// d_t: go to a node, or explore (the destination then comes from the field).
#[derive(Clone, Debug, PartialEq)]
pub enum Decision {
    Object { node_id: NodeId, excerpt: String },
    Explore { excerpt: String },
}

/// What the agent observed after reaching a candidate, from one viewpoint.
#[derive(Clone, Debug, PartialEq)]
pub struct VerificationEvidence {
    pub node_id: NodeId,
    pub modality: Modality,
    /// Best similarity to the goal among this view's detections that lie on the
    /// candidate (within its extent); `None` if the candidate was not seen.
    pub best_similarity: Option<f32>,
    /// Viewpoints used so far for this candidate, this one included.
    pub viewpoints_tried: u32,
    /// Viewpoints allowed before an unconfirmed candidate is rejected.
    pub max_viewpoints: u32,
    /// What the camera showed from this viewpoint, for reasoners that look (a VLM).
    pub view: ViewEvidence,
}

/// One viewpoint's camera evidence: the frame's detections (with their crops) and the
/// node each was merged into.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ViewEvidence {
    pub width_px: u32,
    pub height_px: u32,
    pub detections: Vec<(NodeId, Detection)>,
}

/// A verdict and the reason, stored in the node's feedback.
#[derive(Clone, Debug, PartialEq)]
pub struct Verdict {
    pub outcome: VerificationOutcome,
    pub note: String,
}

/// Chooses destinations and verifies candidates.
pub trait Reasoner {
    fn name(&self) -> &str;
    fn decide(&mut self, context: &DecisionContext<'_>) -> Decision;
    fn verify(&mut self, evidence: &VerificationEvidence) -> Verdict;
}

/// Similarity thresholds of the rule reasoner for one goal modality.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModalityThresholds {
    /// A candidate needs this much raw similarity to be chosen as the object.
    pub select_similarity: f32,
    /// Verification says Yes at or above this similarity.
    pub verify_yes: f32,
    /// Verification says No-Confirmed below this similarity.
    pub verify_no: f32,
}

/// Thresholds of [`RuleReasoner`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RuleConfig {
    pub category: ModalityThresholds,
    pub language: ModalityThresholds,
    pub image: ModalityThresholds,
    /// A candidate must also clear this relevance (similarity − baseline).
    pub min_relevance: f32,
    /// Visits of one node per subtask before it is no longer chosen.
    pub max_visits: u32,
    /// A candidate needs this many detections behind it (ApexNav and SG-Nav require
    /// repeated observations before a target is believed).
    pub min_observations: u32,
    /// A candidate not seen at all from its last viewpoint is rejected (else it is left
    /// uncertain, to be chosen again within `max_visits`).
    pub unseen_rejects: bool,
    /// A node found unreachable may be chosen again this many decisions later (the map
    /// has grown since, and a route that stalled may exist now); `None`: never again in
    /// the subtask. `max_visits` still bounds the tries.
    pub unreachable_retry_decisions: Option<u32>,
    /// How a candidate is chosen among those that pass the gates. `None`: the highest
    /// relevance (nearer on ties). `Some(ε)`: the nearest of those whose similarity (the
    /// modality's match: the label for a category, the facts for a description or a
    /// picture) is within ε of the best one's — any instance of a category will do, so
    /// the nearest is the one to take.
    pub nearest_within: Option<f32>,
    /// With `nearest_within`: of the best matches, only those with this many detections
    /// (when any has them): a single sighting nearby is more often a confused label.
    pub nearest_min_observations: u32,
}

impl Default for RuleConfig {
    fn default() -> Self {
        // Calibrated on all-MiniLM-L6-v2 (`cargo run -p cgfm-embed --example similarity`):
        // a category word against itself scores 1.0, against close categories 0.7–0.9
        // (mug/coffee mug 0.89, sofa/couch 0.86) and against others mostly below 0.6. A
        // description against the right object's context text ("the red ceramic mug on
        // the counter next to the sink") scores 0.85–0.98, against another instance of
        // the category 0.7–0.9 (colour words move MiniLM little), against another
        // category below 0.6.
        Self {
            category: ModalityThresholds {
                select_similarity: 0.80,
                verify_yes: 0.80,
                verify_no: 0.60,
            },
            language: ModalityThresholds {
                select_similarity: 0.80,
                verify_yes: 0.84,
                verify_no: 0.65,
            },
            image: ModalityThresholds {
                select_similarity: 0.80,
                verify_yes: 0.85,
                verify_no: 0.65,
            },
            min_relevance: 0.05,
            max_visits: 2,
            min_observations: 1,
            unseen_rejects: true,
            unreachable_retry_decisions: None,
            nearest_within: None,
            nearest_min_observations: 1,
        }
    }
}

impl RuleConfig {
    /// The tunables [`RuleConfig::set`] accepts.
    pub const TUNABLES: &'static [(&'static str, &'static str)] = &[
        ("rule-min-observations", "detections a candidate needs"),
        ("rule-max-visits", "visits of one node per subtask"),
        ("rule-min-relevance", "relevance a candidate needs"),
        (
            "rule-category-select",
            "similarity to choose a category candidate",
        ),
        ("rule-language-select", "… a language candidate"),
        ("rule-image-select", "… an image candidate"),
        ("rule-category-yes", "similarity for Yes on a category goal"),
        ("rule-language-yes", "… a language goal"),
        ("rule-image-yes", "… an image goal"),
        (
            "rule-language-no",
            "below this, No-Confirmed on a language goal",
        ),
        ("rule-image-no", "… an image goal"),
        (
            "rule-unseen-rejects",
            "on|off: a candidate not seen from its last viewpoint is rejected",
        ),
        (
            "rule-unreachable-retry",
            "N|off: a node found unreachable may be chosen again N decisions later",
        ),
        (
            "rule-nearest-min-observations",
            "with rule-nearest-within: of the best matches, those with this many detections if any",
        ),
        (
            "rule-nearest-within",
            "ε|off: choose the nearest candidate whose similarity is within ε of the best (off: the most relevant)",
        ),
    ];

    /// Sets one tunable by name (see [`RuleConfig::TUNABLES`]).
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), String> {
        let number = value
            .parse::<f32>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("{key}: expected a number, got '{value}'"));
        match key {
            "rule-min-observations" | "rule-max-visits" | "rule-nearest-min-observations" => {
                let n = value
                    .parse::<u32>()
                    .map_err(|_| format!("{key}: expected a whole number, got '{value}'"))?;
                match key {
                    "rule-max-visits" => self.max_visits = n,
                    "rule-min-observations" => self.min_observations = n,
                    _ => self.nearest_min_observations = n,
                }
            }
            "rule-min-relevance" => self.min_relevance = number?,
            "rule-category-select" => self.category.select_similarity = number?,
            "rule-language-select" => self.language.select_similarity = number?,
            "rule-image-select" => self.image.select_similarity = number?,
            "rule-category-yes" => self.category.verify_yes = number?,
            "rule-language-yes" => self.language.verify_yes = number?,
            "rule-image-yes" => self.image.verify_yes = number?,
            "rule-language-no" => self.language.verify_no = number?,
            "rule-image-no" => self.image.verify_no = number?,
            "rule-unseen-rejects" => {
                self.unseen_rejects = match value {
                    "on" => true,
                    "off" => false,
                    _ => return Err(format!("{key}: expected on or off, got '{value}'")),
                }
            }
            "rule-unreachable-retry" => {
                self.unreachable_retry_decisions = match value {
                    "off" => None,
                    _ => Some(value.parse::<u32>().map_err(|_| {
                        format!("{key}: expected a whole number or off, got '{value}'")
                    })?),
                }
            }
            "rule-nearest-within" => {
                self.nearest_within = match value {
                    "off" => None,
                    _ => Some(number?),
                }
            }
            _ => return Err(format!("unknown tunable '{key}'")),
        }
        Ok(())
    }

    pub fn thresholds(&self, modality: Modality) -> ModalityThresholds {
        match modality {
            Modality::Category => self.category,
            Modality::Language => self.language,
            Modality::Image => self.image,
        }
    }
}

/// Best relevant node above the thresholds → Object, else Explore; verification by
/// feature similarity.
#[derive(Clone, Debug, Default)]
pub struct RuleReasoner {
    pub config: RuleConfig,
}

impl RuleReasoner {
    pub fn new(config: RuleConfig) -> Self {
        Self { config }
    }
}

impl Reasoner for RuleReasoner {
    fn name(&self) -> &str {
        "rule"
    }

    fn decide(&mut self, context: &DecisionContext<'_>) -> Decision {
        let thresholds = self.config.thresholds(context.modality);
        let eligible: Vec<&Candidate> = context
            .candidates
            .iter()
            .filter(|c| {
                !c.rejected
                    && c.distance_m.is_some()
                    && c.relevance >= self.config.min_relevance
                    && c.observations >= self.config.min_observations
                    && c.similarity >= thresholds.select_similarity
                    && !context.memory.ruled_out_at(
                        c.node_id.0,
                        context.cycle,
                        self.config.unreachable_retry_decisions,
                    )
                    && context.memory.visits_of(c.node_id.0) < self.config.max_visits
            })
            .collect();
        let nearer = |a: &&Candidate, b: &&Candidate| {
            a.distance_m
                .unwrap_or(f64::INFINITY)
                .total_cmp(&b.distance_m.unwrap_or(f64::INFINITY))
        };
        let best = match self.config.nearest_within {
            // Highest relevance; nearer first on ties; then the smaller id.
            None => eligible.into_iter().min_by(|a, b| {
                b.relevance
                    .total_cmp(&a.relevance)
                    .then(nearer(a, b))
                    .then(a.node_id.cmp(&b.node_id))
            }),
            // The nearest of the best matches; then the more relevant, the smaller id.
            Some(within) => {
                let top = eligible
                    .iter()
                    .map(|c| c.similarity)
                    .fold(f32::NEG_INFINITY, f32::max);
                let matches: Vec<&Candidate> = eligible
                    .into_iter()
                    .filter(|c| c.similarity >= top - within)
                    .collect();
                let seen_enough = matches
                    .iter()
                    .any(|c| c.observations >= self.config.nearest_min_observations);
                matches
                    .into_iter()
                    .filter(|c| {
                        !seen_enough || c.observations >= self.config.nearest_min_observations
                    })
                    .min_by(|a, b| {
                        nearer(a, b)
                            .then(b.relevance.total_cmp(&a.relevance))
                            .then(a.node_id.cmp(&b.node_id))
                    })
            }
        };
        match best {
            Some(c) => Decision::Object {
                node_id: c.node_id,
                excerpt: format!(
                    "{} (node {}): similarity {:.2}, relevance {:.2}",
                    c.description, c.node_id.0, c.similarity, c.relevance
                ),
            },
            None => Decision::Explore {
                excerpt: format!(
                    "no candidate above similarity {:.2} among {}",
                    thresholds.select_similarity,
                    context.candidates.len()
                ),
            },
        }
    }

    fn verify(&mut self, evidence: &VerificationEvidence) -> Verdict {
        let thresholds = self.config.thresholds(evidence.modality);
        let exhausted = evidence.viewpoints_tried >= evidence.max_viewpoints;
        match evidence.best_similarity {
            Some(s) if s >= thresholds.verify_yes => Verdict {
                outcome: VerificationOutcome::Yes,
                note: format!("seen again, similarity {s:.2}"),
            },
            Some(s) if s < thresholds.verify_no => Verdict {
                outcome: VerificationOutcome::NoConfirmed,
                note: format!("seen, similarity {s:.2} below {:.2}", thresholds.verify_no),
            },
            Some(s) if !exhausted => Verdict {
                outcome: VerificationOutcome::NoUncertain,
                note: format!("similarity {s:.2} inconclusive"),
            },
            None if !exhausted => Verdict {
                outcome: VerificationOutcome::NoUncertain,
                note: "not seen from this viewpoint".to_owned(),
            },
            None if !self.config.unseen_rejects => Verdict {
                outcome: VerificationOutcome::NoUncertain,
                note: format!(
                    "not seen from {} viewpoint(s): left for later",
                    evidence.viewpoints_tried
                ),
            },
            _ => Verdict {
                outcome: VerificationOutcome::NoConfirmed,
                note: format!(
                    "not confirmed after {} viewpoint(s)",
                    evidence.viewpoints_tried
                ),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::memory::{DecisionRecord, DestinationKind, VisitOutcome};

    fn candidate(id: u64, similarity: f32, relevance: f32, rejected: bool) -> Candidate {
        Candidate {
            node_id: NodeId(id),
            category: "mug".into(),
            description: "red mug".into(),
            relevance,
            similarity,
            rejected,
            distance_m: Some(2.0),
            observations: 3,
        }
    }

    fn decide(candidates: &[Candidate], memory: &DecisionMemory) -> Decision {
        RuleReasoner::default().decide(&DecisionContext {
            cycle: 1,
            modality: Modality::Category,
            goal_text: "mug",
            candidates,
            memory,
            graph: None,
            goal: None,
        })
    }

    #[test]
    fn best_relevant_node_wins_and_weak_ones_mean_explore() {
        let memory = DecisionMemory::new();
        let candidates = [
            candidate(1, 0.85, 0.5, false),
            candidate(2, 0.99, 0.7, false),
            candidate(3, 0.5, 0.3, false),
        ];
        assert!(matches!(
            decide(&candidates, &memory),
            Decision::Object {
                node_id: NodeId(2),
                ..
            }
        ));
        assert!(matches!(
            decide(&candidates[2..], &memory),
            Decision::Explore { .. }
        ));
    }

    #[test]
    fn nearest_within_takes_the_nearest_of_the_best_matches() {
        let memory = DecisionMemory::new();
        let at = |id, similarity, relevance, distance_m| Candidate {
            distance_m: Some(distance_m),
            ..candidate(id, similarity, relevance, false)
        };
        // 1: the most relevant, far; 2: as good a match, near; 3: nearer still, but a
        // weaker match.
        let candidates = [
            at(1, 0.97, 0.7, 11.0),
            at(2, 0.96, 0.6, 2.0),
            at(3, 0.85, 0.6, 1.0),
        ];
        let chosen = |config: RuleConfig, candidates: &[Candidate]| match RuleReasoner::new(config)
            .decide(&DecisionContext {
                cycle: 1,
                modality: Modality::Language,
                goal_text: "the cream candle on the side table",
                candidates,
                memory: &memory,
                graph: None,
                goal: None,
            }) {
            Decision::Object { node_id, .. } => node_id.0,
            other => panic!("expected an object, got {other:?}"),
        };
        let mut config = RuleConfig::default();
        assert_eq!(chosen(config, &candidates), 1, "today: by relevance");
        config.set("rule-nearest-within", "0.03").unwrap();
        assert_eq!(chosen(config, &candidates), 2);
        config.set("rule-nearest-within", "0.2").unwrap();
        assert_eq!(chosen(config, &candidates), 3);
        // Of the best matches, those detected often enough: none has 5 here, so all
        // count; once node 2 has, it is taken over the nearer node 3.
        config.set("rule-nearest-min-observations", "5").unwrap();
        assert_eq!(chosen(config, &candidates), 3);
        let mut well_seen = candidates.clone();
        well_seen[1].observations = 6;
        assert_eq!(chosen(config, &well_seen), 2);
        config.set("rule-nearest-min-observations", "1").unwrap();
        config.set("rule-nearest-within", "off").unwrap();
        assert_eq!(config, RuleConfig::default());
        assert!(config.set("rule-nearest-within", "near").is_err());
    }

    #[test]
    fn rejected_or_ruled_out_nodes_are_not_chosen_again() {
        let mut memory = DecisionMemory::new();
        let candidates = [
            candidate(1, 0.99, 0.7, true),
            candidate(2, 0.95, 0.6, false),
        ];
        assert!(matches!(
            decide(&candidates, &memory),
            Decision::Object {
                node_id: NodeId(2),
                ..
            }
        ));
        memory.push(DecisionRecord {
            cycle: 1,
            kind: DestinationKind::Object,
            node_id: Some(2),
            category: Some("mug".into()),
            excerpt: String::new(),
            outcome: VisitOutcome::Unreachable,
        });
        assert!(matches!(
            decide(&candidates, &memory),
            Decision::Explore { .. }
        ));
    }

    #[test]
    fn verification_by_similarity() {
        let mut reasoner = RuleReasoner::default();
        let mut evidence = VerificationEvidence {
            node_id: NodeId(1),
            modality: Modality::Category,
            best_similarity: Some(0.95),
            viewpoints_tried: 1,
            max_viewpoints: 2,
            view: ViewEvidence::default(),
        };
        assert_eq!(reasoner.verify(&evidence).outcome, VerificationOutcome::Yes);
        evidence.best_similarity = Some(0.7);
        assert_eq!(
            reasoner.verify(&evidence).outcome,
            VerificationOutcome::NoUncertain
        );
        evidence.best_similarity = None;
        assert_eq!(
            reasoner.verify(&evidence).outcome,
            VerificationOutcome::NoUncertain
        );
        evidence.viewpoints_tried = 2;
        assert_eq!(
            reasoner.verify(&evidence).outcome,
            VerificationOutcome::NoConfirmed
        );
        // Unless an unseen candidate is left for later.
        let mut lenient = RuleReasoner::new(RuleConfig {
            unseen_rejects: false,
            ..RuleConfig::default()
        });
        assert_eq!(
            lenient.verify(&evidence).outcome,
            VerificationOutcome::NoUncertain
        );
        evidence.viewpoints_tried = 1;
        evidence.best_similarity = Some(0.3);
        assert_eq!(
            reasoner.verify(&evidence).outcome,
            VerificationOutcome::NoConfirmed
        );
    }
}
