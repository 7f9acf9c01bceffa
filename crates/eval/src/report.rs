//! SR / SPL aggregation shaped like the paper's Table I: overall and per goal modality,
//! in percent, with subtask counts; JSON keys `policy`, `episodes`, `subtasks`,
//! `overall`, `category`, `language`, `image` (each `{sr, spl, n}`), plus the split by
//! subtask kind (`explore`, `retrieve`) and, from `cgfm eval`, the scene graph's quality.
//! Over several seeds: mean ± sd per policy and paired differences between policies
//! (statistics in [`crate::stats`]).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::stats::{MeanSd, PairedDiff};
use cgfm_agent::Modality;

/// Whether a subtask's goal was already in the agent's map when it started. A lifelong
/// agent should retrieve remembered objects cheaply and explore only for new ones; the
/// split shows which of the two a policy is good at.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SubtaskKind {
    /// No node of the agent's graph lay on a goal instance at the start.
    Explore,
    /// A node lay on a goal instance at the start (the object had been seen).
    Retrieve,
}

impl SubtaskKind {
    pub const ALL: [SubtaskKind; 2] = [SubtaskKind::Explore, SubtaskKind::Retrieve];

    pub fn name(self) -> &'static str {
        match self {
            SubtaskKind::Explore => "explore",
            SubtaskKind::Retrieve => "retrieve",
        }
    }
}

/// How one subtask ended, as scored by the simulator's metrics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubtaskOutcome {
    pub episode_id: String,
    pub subtask_index: usize,
    pub modality: Modality,
    pub goal: String,
    pub success: bool,
    /// S · l / max(l, p), in [0, 1].
    pub spl: f64,
    pub actions: u32,
    pub path_m: f64,
    pub shortest_m: f64,
    /// Why it ended: "stopped", "budget", "no destination", ...
    pub end_reason: String,
    /// Explore or retrieve, judged against ground truth by the evaluation harness; `None`
    /// where the agent's graph is not at hand (the process graph's simulator stage).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kind: Option<SubtaskKind>,
    /// For a failed subtask that called stop: where it stopped relative to the goal,
    /// judged against ground truth (`None` for successes and unjudged runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_miss: Option<StopMiss>,
    /// Whether, when the subtask ended, a node lying on a goal instance had been rejected
    /// for this goal (a verification that said no to the right object), judged against
    /// ground truth; `None` for unjudged runs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_rejected: Option<bool>,
    /// For a failed subtask that called stop after an approach: the geodesic distance from
    /// the stop cell the agent had chosen to the nearest viewpoint (ground truth; `None`
    /// otherwise). Near 0 while the stop itself missed: the robot arrived short of a good
    /// cell; larger: the cell itself was not a viewpoint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_cell_viewpoint_m: Option<f64>,
}

/// Why a stop that was called failed (ground truth, for the report only).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StopMiss {
    /// Within 1.5 m of a goal instance's footprint but not on a viewpoint: the right
    /// object, the wrong place to stand. `viewpoint_m` is the geodesic distance from the
    /// stop to the nearest viewpoint.
    BesideGoal { viewpoint_m: f64 },
    /// Farther from every goal instance: another object was taken for the goal.
    WrongObject { viewpoint_m: f64 },
}

/// SR and SPL in percent over `n` subtasks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Score {
    pub sr: f64,
    pub spl: f64,
    pub n: usize,
}

impl Score {
    pub fn of<'a>(outcomes: impl IntoIterator<Item = &'a SubtaskOutcome>) -> Self {
        let (mut n, mut successes, mut spl_sum) = (0usize, 0usize, 0.0f64);
        for o in outcomes {
            n += 1;
            successes += usize::from(o.success);
            spl_sum += if o.success { o.spl } else { 0.0 };
        }
        if n == 0 {
            return Self::default();
        }
        Self {
            sr: 100.0 * successes as f64 / n as f64,
            spl: 100.0 * spl_sum / n as f64,
            n,
        }
    }
}

/// How well an episode's final scene graph matches the scene (evaluation only; the agent
/// never sees it). Counts; the rates are derived from them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeQuality {
    /// Nodes in the graph.
    pub nodes: usize,
    /// Nodes lying on some ground-truth object.
    pub assigned: usize,
    /// Distinct ground-truth objects with at least one node.
    pub objects_seen: usize,
    /// Assigned nodes whose category equals their object's.
    pub label_matches: usize,
    /// Of those, the ones beyond the first on their object: the object's parts seen
    /// apart (the other extras carry another label: a confused label, or a small object's
    /// node that drifted onto its support).
    #[serde(default)]
    pub same_label_extras: usize,
}

impl EpisodeQuality {
    /// Assigned nodes per object seen: 1 is one node per object, more means duplicates.
    pub fn nodes_per_object(&self) -> Option<f64> {
        (self.objects_seen > 0).then(|| self.assigned as f64 / self.objects_seen as f64)
    }

    /// Share of assigned nodes labelled with their object's category.
    pub fn label_agreement(&self) -> Option<f64> {
        (self.assigned > 0).then(|| self.label_matches as f64 / self.assigned as f64)
    }

    /// Share of nodes on no object (false positives, or nodes drifted off their object).
    pub fn unassigned_share(&self) -> Option<f64> {
        (self.nodes > 0).then(|| (self.nodes - self.assigned) as f64 / self.nodes as f64)
    }

    /// Share of the extra nodes (beyond one per object seen) that carry their object's
    /// label.
    pub fn extras_same_label(&self) -> Option<f64> {
        let extras = self.assigned.saturating_sub(self.objects_seen);
        (extras > 0).then(|| self.same_label_extras as f64 / extras as f64)
    }
}

/// Per-episode graph quality averaged over a policy's episodes (each rate over the
/// episodes where it is defined).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraphQuality {
    pub nodes_per_object: Option<f64>,
    pub label_agreement: Option<f64>,
    pub unassigned_share: Option<f64>,
    /// [`EpisodeQuality::extras_same_label`], over all episodes' extra nodes.
    #[serde(default)]
    pub extras_same_label: Option<f64>,
    pub episodes: usize,
}

impl GraphQuality {
    pub fn mean_of(episodes: &[EpisodeQuality]) -> Self {
        let mean = |f: fn(&EpisodeQuality) -> Option<f64>| {
            let values: Vec<f64> = episodes.iter().filter_map(f).collect();
            (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
        };
        Self {
            nodes_per_object: mean(EpisodeQuality::nodes_per_object),
            label_agreement: mean(EpisodeQuality::label_agreement),
            unassigned_share: mean(EpisodeQuality::unassigned_share),
            extras_same_label: EpisodeQuality {
                assigned: episodes.iter().map(|e| e.assigned).sum(),
                objects_seen: episodes.iter().map(|e| e.objects_seen).sum(),
                same_label_extras: episodes.iter().map(|e| e.same_label_extras).sum(),
                ..EpisodeQuality::default()
            }
            .extras_same_label(),
            episodes: episodes.len(),
        }
    }

    /// "1.32 nodes per object seen, label agreement 84.0 %, unassigned 11.5 % (36
    /// episodes); extra nodes with their object's label 69.0 %".
    pub fn line(&self) -> String {
        let percent = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{:.1} %", 100.0 * v));
        format!(
            "{} nodes per object seen, label agreement {}, unassigned {} ({} episodes); \
             extra nodes with their object's label {}",
            self.nodes_per_object
                .map_or("-".to_owned(), |v| format!("{v:.2}")),
            percent(self.label_agreement),
            percent(self.unassigned_share),
            self.episodes,
            percent(self.extras_same_label),
        )
    }
}

/// What the failed subtasks of one policy have in common, from [`SubtaskOutcome::stop_miss`]
/// and the end reason.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FailureBreakdown {
    pub failures: usize,
    /// Stopped within [`crate::runner::BESIDE_GOAL_M`] of a goal instance, off its viewpoints.
    pub beside_goal: usize,
    /// Median geodesic distance from those stops to the nearest viewpoint.
    pub beside_goal_median_m: Option<f64>,
    /// Stopped at another object.
    pub wrong_object: usize,
    /// Ran out of the step budget (or, with continuous motion, of time).
    pub out_of_steps: usize,
    /// Stopped with nothing left to explore (or no destination).
    pub gave_up: usize,
    /// Failures (of any kind above) in which a node on a goal instance had been rejected
    /// for the goal.
    #[serde(default)]
    pub goal_rejected: usize,
    /// Stops beside the goal whose chosen stop cell was itself on a viewpoint (within the
    /// success distance): lost on arrival, not on the choice of the cell.
    #[serde(default)]
    pub beside_goal_cell_on_viewpoint: usize,
}

impl FailureBreakdown {
    pub fn of<'a>(outcomes: impl IntoIterator<Item = &'a SubtaskOutcome>) -> Self {
        let mut b = Self::default();
        let mut gaps = Vec::new();
        for o in outcomes.into_iter().filter(|o| !o.success) {
            b.failures += 1;
            b.goal_rejected += usize::from(o.goal_rejected == Some(true));
            match o.stop_miss {
                Some(StopMiss::BesideGoal { viewpoint_m }) => {
                    b.beside_goal += 1;
                    b.beside_goal_cell_on_viewpoint += usize::from(
                        o.stop_cell_viewpoint_m
                            .is_some_and(|d| d < cgfm_sim::metrics::SUCCESS_DISTANCE_M),
                    );
                    if viewpoint_m.is_finite() {
                        gaps.push(viewpoint_m);
                    }
                }
                Some(StopMiss::WrongObject { .. }) => b.wrong_object += 1,
                None if o.end_reason.ends_with("budget exhausted") => b.out_of_steps += 1,
                None => b.gave_up += 1,
            }
        }
        gaps.sort_by(f64::total_cmp);
        b.beside_goal_median_m = (!gaps.is_empty()).then(|| crate::stats::quantile(&gaps, 0.5));
        b
    }

    /// "80 failures: 40 stopped beside the goal (median 0.52 m from a viewpoint), …".
    pub fn line(&self) -> String {
        format!(
            "{} failures: {} stopped beside the goal (median {} from a viewpoint; {} of them had chosen a stop cell on a viewpoint), {} at another object, {} out of budget, {} gave up; in {} a true goal instance had been rejected",
            self.failures,
            self.beside_goal,
            self.beside_goal_median_m
                .map_or("-".to_owned(), |m| format!("{m:.2} m")),
            self.beside_goal_cell_on_viewpoint,
            self.wrong_object,
            self.out_of_steps,
            self.gave_up,
            self.goal_rejected
        )
    }
}

/// One policy's row of the table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicySummary {
    pub policy: String,
    pub episodes: usize,
    pub subtasks: usize,
    pub overall: Score,
    pub category: Score,
    pub language: Score,
    pub image: Score,
    /// Subtasks whose goal was not yet in the agent's graph.
    #[serde(default)]
    pub explore: Score,
    /// Subtasks whose goal was already in the agent's graph.
    #[serde(default)]
    pub retrieve: Score,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub graph_quality: Option<GraphQuality>,
}

impl PolicySummary {
    pub fn new(policy: &str, episodes: usize, outcomes: &[SubtaskOutcome]) -> Self {
        let of = |m: Modality| Score::of(outcomes.iter().filter(|o| o.modality == m));
        let of_kind = |k: SubtaskKind| Score::of(outcomes.iter().filter(|o| o.kind == Some(k)));
        Self {
            policy: policy.to_owned(),
            episodes,
            subtasks: outcomes.len(),
            overall: Score::of(outcomes),
            category: of(Modality::Category),
            language: of(Modality::Language),
            image: of(Modality::Image),
            explore: of_kind(SubtaskKind::Explore),
            retrieve: of_kind(SubtaskKind::Retrieve),
            graph_quality: None,
        }
    }

    /// The summary with its episodes' mean graph quality.
    pub fn with_quality(mut self, episodes: &[EpisodeQuality]) -> Self {
        self.graph_quality = Some(GraphQuality::mean_of(episodes));
        self
    }
}

fn rate(score: &Score, value: f64) -> String {
    if score.n == 0 {
        "-".to_owned()
    } else {
        format!("{value:.1}")
    }
}

/// The rows side by side as a Markdown table (Table I's columns, the explore / retrieve
/// split, counts); "-" where a column has no subtasks.
pub fn markdown_table(rows: &[PolicySummary]) -> String {
    let mut out = String::new();
    out.push_str("| policy | SR overall | SR category | SR language | SR image | SPL overall | SPL category | SPL language | SPL image | SR explore | SPL explore | SR retrieve | SPL retrieve | subtasks (cat/lang/img) | explore/retrieve |\n");
    out.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|\n");
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} ({}/{}/{}) | {}/{} |\n",
            r.policy,
            rate(&r.overall, r.overall.sr),
            rate(&r.category, r.category.sr),
            rate(&r.language, r.language.sr),
            rate(&r.image, r.image.sr),
            rate(&r.overall, r.overall.spl),
            rate(&r.category, r.category.spl),
            rate(&r.language, r.language.spl),
            rate(&r.image, r.image.spl),
            rate(&r.explore, r.explore.sr),
            rate(&r.explore, r.explore.spl),
            rate(&r.retrieve, r.retrieve.sr),
            rate(&r.retrieve, r.retrieve.spl),
            r.subtasks,
            r.category.n,
            r.language.n,
            r.image.n,
            r.explore.n,
            r.retrieve.n,
        ));
    }
    out
}

/// One line per policy with its mean graph quality (policies without one are skipped).
pub fn graph_quality_lines(rows: &[PolicySummary]) -> String {
    rows.iter()
        .filter_map(|r| {
            r.graph_quality
                .map(|q| format!("graph quality — {}: {}\n", r.policy, q.line()))
        })
        .collect()
}

/// SR and SPL of one column over seeds (seeds where the column has no subtasks are
/// left out); `n` is the column's subtasks summed over seeds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ScoreSpread {
    pub sr: MeanSd,
    pub spl: MeanSd,
    pub n: usize,
}

impl ScoreSpread {
    pub fn of(scores: &[Score]) -> Self {
        let present: Vec<&Score> = scores.iter().filter(|s| s.n > 0).collect();
        let sr: Vec<f64> = present.iter().map(|s| s.sr).collect();
        let spl: Vec<f64> = present.iter().map(|s| s.spl).collect();
        Self {
            sr: MeanSd::of(&sr),
            spl: MeanSd::of(&spl),
            n: scores.iter().map(|s| s.n).sum(),
        }
    }
}

/// One policy over several seeds: mean ± sd over seeds of every column.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicySpread {
    pub policy: String,
    pub seeds: usize,
    /// Summed over seeds.
    pub episodes: usize,
    pub subtasks: usize,
    pub overall: ScoreSpread,
    pub category: ScoreSpread,
    pub language: ScoreSpread,
    pub image: ScoreSpread,
    pub explore: ScoreSpread,
    pub retrieve: ScoreSpread,
    /// Mean over every episode of every seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub graph_quality: Option<GraphQuality>,
}

impl PolicySpread {
    /// From one policy's per-seed summaries.
    pub fn over(per_seed: &[&PolicySummary]) -> Self {
        let spread = |f: fn(&PolicySummary) -> Score| {
            ScoreSpread::of(&per_seed.iter().map(|s| f(s)).collect::<Vec<_>>())
        };
        Self {
            policy: per_seed
                .first()
                .map(|s| s.policy.clone())
                .unwrap_or_default(),
            seeds: per_seed.len(),
            episodes: per_seed.iter().map(|s| s.episodes).sum(),
            subtasks: per_seed.iter().map(|s| s.subtasks).sum(),
            overall: spread(|s| s.overall),
            category: spread(|s| s.category),
            language: spread(|s| s.language),
            image: spread(|s| s.image),
            explore: spread(|s| s.explore),
            retrieve: spread(|s| s.retrieve),
            graph_quality: None,
        }
    }

    pub fn with_quality(mut self, episodes: &[EpisodeQuality]) -> Self {
        self.graph_quality = Some(GraphQuality::mean_of(episodes));
        self
    }
}

fn mean_sd_cell(s: &MeanSd) -> String {
    if s.n == 0 {
        "-".to_owned()
    } else {
        format!("{:.1} ± {:.1}", s.mean, s.sd)
    }
}

/// Mean ± sd over seeds, per policy, in the columns of [`markdown_table`].
pub fn markdown_spread_table(rows: &[PolicySpread]) -> String {
    let mut out = String::new();
    out.push_str("| policy | SR overall | SR category | SR language | SR image | SPL overall | SPL category | SPL language | SPL image | SR explore | SPL explore | SR retrieve | SPL retrieve | seeds | subtasks (cat/lang/img) | explore/retrieve |\n");
    out.push_str(
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|\n",
    );
    for r in rows {
        let columns = [
            &r.overall.sr,
            &r.category.sr,
            &r.language.sr,
            &r.image.sr,
            &r.overall.spl,
            &r.category.spl,
            &r.language.spl,
            &r.image.spl,
            &r.explore.sr,
            &r.explore.spl,
            &r.retrieve.sr,
            &r.retrieve.spl,
        ];
        out.push_str(&format!("| {} |", r.policy));
        for c in columns {
            out.push_str(&format!(" {} |", mean_sd_cell(c)));
        }
        out.push_str(&format!(
            " {} | {} ({}/{}/{}) | {}/{} |\n",
            r.seeds, r.subtasks, r.category.n, r.language.n, r.image.n, r.explore.n, r.retrieve.n
        ));
    }
    out
}

/// A subtask outcome of the run with benchmark seed `seed`: (seed, episode, subtask)
/// identifies it across policies.
#[derive(Clone, Debug, PartialEq)]
pub struct SeededOutcome {
    pub seed: u64,
    pub outcome: SubtaskOutcome,
}

type PairKey<'a> = (u64, &'a str, usize);

fn pair_key(s: &SeededOutcome) -> PairKey<'_> {
    (
        s.seed,
        s.outcome.episode_id.as_str(),
        s.outcome.subtask_index,
    )
}

/// Paired SR and SPL differences (percentage points) of one column.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PairedScore {
    pub sr: PairedDiff,
    pub spl: PairedDiff,
}

/// `reference` − `baseline` on the subtasks both ran, overall and per modality. Kinds
/// are not paired: each policy classifies a subtask by its own graph.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairedComparison {
    pub reference: String,
    pub baseline: String,
    pub overall: PairedScore,
    pub category: PairedScore,
    pub language: PairedScore,
    pub image: PairedScore,
}

impl PairedComparison {
    /// Pairs subtasks by (seed, episode_id, subtask_index); subtasks only one side has
    /// are left out. A pair's SR difference is 100 · (success_ref − success_base), its
    /// SPL difference 100 · (SPL_ref − SPL_base) with a failure's SPL counted as 0 (as
    /// [`Score::of`] does), so the mean difference is the difference of the rates.
    pub fn of(
        reference: &str,
        reference_outcomes: &[SeededOutcome],
        baseline: &str,
        baseline_outcomes: &[SeededOutcome],
    ) -> Self {
        let base: BTreeMap<PairKey<'_>, &SubtaskOutcome> = baseline_outcomes
            .iter()
            .map(|s| (pair_key(s), &s.outcome))
            .collect();
        // Sorted by key: the bootstrap sees the pairs in an order that does not depend on
        // how the episodes were scheduled.
        let refs: BTreeMap<PairKey<'_>, &SubtaskOutcome> = reference_outcomes
            .iter()
            .map(|s| (pair_key(s), &s.outcome))
            .collect();
        let pairs: Vec<(&SubtaskOutcome, &SubtaskOutcome)> = refs
            .iter()
            .filter_map(|(k, r)| base.get(k).map(|b| (*r, *b)))
            .collect();
        let spl = |o: &SubtaskOutcome| if o.success { o.spl } else { 0.0 };
        let column = |modality: Option<Modality>| {
            let chosen: Vec<&(&SubtaskOutcome, &SubtaskOutcome)> = pairs
                .iter()
                .filter(|(r, _)| modality.is_none_or(|m| r.modality == m))
                .collect();
            let sr: Vec<f64> = chosen
                .iter()
                .map(|(r, b)| {
                    100.0 * (f64::from(u8::from(r.success)) - f64::from(u8::from(b.success)))
                })
                .collect();
            let spl: Vec<f64> = chosen
                .iter()
                .map(|(r, b)| 100.0 * (spl(r) - spl(b)))
                .collect();
            PairedScore {
                sr: PairedDiff::of(&sr),
                spl: PairedDiff::of(&spl),
            }
        };
        Self {
            reference: reference.to_owned(),
            baseline: baseline.to_owned(),
            overall: column(None),
            category: column(Some(Modality::Category)),
            language: column(Some(Modality::Language)),
            image: column(Some(Modality::Image)),
        }
    }
}

fn paired_cell(d: &PairedDiff) -> String {
    if d.n == 0 {
        "-".to_owned()
    } else {
        format!("{:+.1} [{:+.1}, {:+.1}]", d.diff, d.lo, d.hi)
    }
}

/// Paired differences in percentage points with their 95 % bootstrap intervals.
pub fn markdown_paired_table(rows: &[PairedComparison]) -> String {
    let mut out = String::new();
    out.push_str("| paired difference | ΔSR overall | ΔSR category | ΔSR language | ΔSR image | ΔSPL overall | ΔSPL category | ΔSPL language | ΔSPL image | pairs (cat/lang/img) |\n");
    out.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|\n");
    for r in rows {
        out.push_str(&format!(
            "| {} − {} | {} | {} | {} | {} | {} | {} | {} | {} | {} ({}/{}/{}) |\n",
            r.reference,
            r.baseline,
            paired_cell(&r.overall.sr),
            paired_cell(&r.category.sr),
            paired_cell(&r.language.sr),
            paired_cell(&r.image.sr),
            paired_cell(&r.overall.spl),
            paired_cell(&r.category.spl),
            paired_cell(&r.language.spl),
            paired_cell(&r.image.spl),
            r.overall.sr.n,
            r.category.sr.n,
            r.language.sr.n,
            r.image.sr.n,
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(modality: Modality, success: bool, spl: f64) -> SubtaskOutcome {
        SubtaskOutcome {
            episode_id: "e".into(),
            subtask_index: 0,
            modality,
            goal: "mug".into(),
            success,
            spl,
            actions: 10,
            path_m: 2.0,
            shortest_m: 1.0,
            end_reason: "stopped".into(),
            kind: None,
            stop_miss: None,
            goal_rejected: None,
            stop_cell_viewpoint_m: None,
        }
    }

    fn seeded(seed: u64, episode: &str, index: usize, o: &SubtaskOutcome) -> SeededOutcome {
        let mut outcome = o.clone();
        outcome.episode_id = episode.into();
        outcome.subtask_index = index;
        SeededOutcome { seed, outcome }
    }

    #[test]
    fn scores_per_modality_in_percent() {
        let outcomes = [
            outcome(Modality::Category, true, 0.5),
            outcome(Modality::Category, false, 0.9),
            outcome(Modality::Image, true, 1.0),
        ];
        let summary = PolicySummary::new("cgfm", 1, &outcomes);
        assert_eq!(summary.subtasks, 3);
        assert!((summary.category.sr - 50.0).abs() < 1e-9);
        assert!((summary.category.spl - 25.0).abs() < 1e-9);
        assert!((summary.overall.spl - 50.0).abs() < 1e-9);
        assert_eq!(summary.language, Score::default());
        let json = serde_json::to_value(&summary).expect("json");
        for key in [
            "policy", "episodes", "subtasks", "overall", "category", "language", "image",
        ] {
            assert!(json.get(key).is_some(), "{key}");
        }
        assert!(json["overall"].get("sr").is_some() && json["overall"].get("n").is_some());
        assert!(markdown_table(&[summary]).contains("| cgfm | 66.7 |"));
    }

    #[test]
    fn splits_by_kind_and_marks_empty_columns() {
        let mut outcomes = [
            outcome(Modality::Category, true, 0.5),
            outcome(Modality::Category, false, 0.9),
            outcome(Modality::Image, true, 1.0),
        ];
        outcomes[0].kind = Some(SubtaskKind::Retrieve);
        outcomes[1].kind = Some(SubtaskKind::Explore);
        outcomes[2].kind = Some(SubtaskKind::Retrieve);
        let summary = PolicySummary::new("cgfm", 1, &outcomes);
        assert_eq!(
            summary.explore,
            Score {
                sr: 0.0,
                spl: 0.0,
                n: 1
            }
        );
        assert_eq!(
            summary.retrieve,
            Score {
                sr: 100.0,
                spl: 75.0,
                n: 2
            }
        );
        let json = serde_json::to_value(&summary).expect("json");
        assert_eq!(json["retrieve"]["n"], 2);
        assert_eq!(json["explore"]["n"], 1);
        assert!(json.get("graph_quality").is_none());
        let o = serde_json::to_value(&outcomes[0]).expect("json");
        assert_eq!(o["kind"], "retrieve");
        let table = markdown_table(&[summary]);
        // Language has no subtasks: "-", not a made-up 0 %.
        assert!(
            table.contains("| cgfm | 66.7 | 50.0 | - | 100.0 |"),
            "{table}"
        );
        assert!(
            table.contains("| 0.0 | 0.0 | 100.0 | 75.0 | 3 (2/0/1) | 1/2 |"),
            "{table}"
        );
        // Outcomes written before kinds existed still parse.
        let mut old = o.clone();
        old.as_object_mut().expect("object").remove("kind");
        let parsed: SubtaskOutcome = serde_json::from_value(old).expect("parses");
        assert_eq!(parsed.kind, None);
    }

    #[test]
    fn graph_quality_rates_and_means() {
        let q = EpisodeQuality {
            nodes: 10,
            assigned: 8,
            objects_seen: 4,
            label_matches: 6,
            same_label_extras: 3,
        };
        assert_eq!(q.nodes_per_object(), Some(2.0));
        assert_eq!(q.label_agreement(), Some(0.75));
        assert_eq!(q.unassigned_share(), Some(0.2));
        let empty = EpisodeQuality::default();
        assert_eq!(empty.nodes_per_object(), None);
        // The empty episode counts, but defines none of the rates.
        let mean = GraphQuality::mean_of(&[q, empty]);
        assert_eq!(mean.episodes, 2);
        assert_eq!(mean.nodes_per_object, Some(2.0));
        let summary = PolicySummary::new("cgfm", 2, &[]).with_quality(&[q, empty]);
        let lines = graph_quality_lines(&[summary]);
        assert!(
            lines.contains("cgfm: 2.00 nodes per object seen, label agreement 75.0 %, unassigned 20.0 % (2 episodes); extra nodes with their object's label 75.0 %"),
            "{lines}"
        );
    }

    #[test]
    fn spread_over_seeds_skips_seeds_without_subtasks() {
        let a = PolicySummary::new(
            "cgfm",
            1,
            &[
                outcome(Modality::Category, true, 1.0),
                outcome(Modality::Image, true, 1.0),
            ],
        );
        let b = PolicySummary::new("cgfm", 1, &[outcome(Modality::Category, false, 0.0)]);
        let spread = PolicySpread::over(&[&a, &b]);
        assert_eq!((spread.seeds, spread.episodes, spread.subtasks), (2, 2, 3));
        // Overall SR 100 and 0: mean 50, sd √((50² + 50²) / 1) ≈ 70.7.
        assert!((spread.overall.sr.mean - 50.0).abs() < 1e-9);
        assert!((spread.overall.sr.sd - 5000f64.sqrt()).abs() < 1e-9);
        // Only the first seed had an image subtask.
        assert_eq!(spread.image.sr.n, 1);
        assert!((spread.image.sr.mean - 100.0).abs() < 1e-9);
        assert_eq!(spread.language.sr.n, 0);
        let table = markdown_spread_table(&[spread]);
        assert!(table.contains("| cgfm | 50.0 ± 70.7 |"), "{table}");
        assert!(
            table.contains("| - | 100.0 ± 0.0 | 50.0 ± 70.7 |"),
            "{table}"
        );
    }

    #[test]
    fn pairs_by_seed_episode_and_subtask() {
        let ok = outcome(Modality::Category, true, 0.5);
        let fail = outcome(Modality::Category, false, 0.9);
        let img = outcome(Modality::Image, true, 1.0);
        // Same episode id in two seeds: different subtasks, not the same pair.
        let reference = vec![
            seeded(1, "e", 0, &ok),
            seeded(2, "e", 0, &fail),
            seeded(1, "e", 1, &img),
            seeded(1, "only-here", 0, &ok),
        ];
        let baseline = vec![
            seeded(2, "e", 0, &ok),
            seeded(1, "e", 1, &img),
            seeded(1, "e", 0, &fail),
        ];
        let p = PairedComparison::of("cgfm", &reference, "nearest-frontier", &baseline);
        // Pairs: (1,e,0) ok vs fail +100 / +50, (2,e,0) fail vs ok −100 / −50, (1,e,1) 0.
        assert_eq!(p.overall.sr.n, 3);
        assert!(p.overall.sr.diff.abs() < 1e-9);
        assert!(p.overall.spl.diff.abs() < 1e-9);
        assert_eq!(p.category.sr.n, 2);
        assert_eq!(
            p.image.sr,
            PairedDiff {
                diff: 0.0,
                lo: 0.0,
                hi: 0.0,
                n: 1
            }
        );
        assert_eq!(p.language.sr.n, 0);
        assert!(p.overall.sr.lo < 0.0 && p.overall.sr.hi > 0.0, "{p:?}");
        // The order the outcomes arrive in does not matter.
        let mut shuffled = reference.clone();
        shuffled.reverse();
        assert_eq!(
            PairedComparison::of("cgfm", &shuffled, "nearest-frontier", &baseline),
            p
        );
        let table = markdown_paired_table(&[p]);
        assert!(
            table.contains("| cgfm − nearest-frontier | +0.0 ["),
            "{table}"
        );
        assert!(table.contains("| 3 (2/0/1) |"), "{table}");
    }

    #[test]
    fn failures_are_told_apart_by_where_the_stop_was() {
        let with = |success: bool, end: &str, miss: Option<StopMiss>| SubtaskOutcome {
            end_reason: end.into(),
            stop_miss: miss,
            goal_rejected: None,
            stop_cell_viewpoint_m: None,
            ..outcome(Modality::Image, success, 0.0)
        };
        let outcomes = [
            with(true, "stopped", None),
            SubtaskOutcome {
                // The chosen cell was a viewpoint; the robot stopped 0.3 m off it.
                stop_cell_viewpoint_m: Some(0.1),
                ..with(
                    false,
                    "verified",
                    Some(StopMiss::BesideGoal { viewpoint_m: 0.3 }),
                )
            },
            SubtaskOutcome {
                // A cell on a viewpoint, but the stop was at another object: not counted.
                stop_cell_viewpoint_m: Some(0.0),
                ..with(
                    false,
                    "verified",
                    Some(StopMiss::WrongObject { viewpoint_m: 3.0 }),
                )
            },
            with(
                false,
                "verified",
                Some(StopMiss::BesideGoal { viewpoint_m: 0.5 }),
            ),
            with(
                false,
                "verified",
                Some(StopMiss::BesideGoal { viewpoint_m: 0.9 }),
            ),
            with(
                false,
                "verified",
                Some(StopMiss::WrongObject { viewpoint_m: 7.0 }),
            ),
            with(false, "step budget exhausted", None),
            // Continuous motion's budget is a time.
            with(false, "time budget exhausted", None),
            with(false, "nothing left to explore", None),
        ];
        let b = FailureBreakdown::of(&outcomes);
        assert_eq!(
            (
                b.failures,
                b.beside_goal,
                b.wrong_object,
                b.out_of_steps,
                b.gave_up
            ),
            (8, 3, 2, 2, 1)
        );
        assert_eq!(b.beside_goal_median_m, Some(0.5));
        assert_eq!(b.beside_goal_cell_on_viewpoint, 1);
        assert!(b.line().starts_with(
            "8 failures: 3 stopped beside the goal (median 0.50 m from a viewpoint; 1 of them had chosen a stop cell on a viewpoint)"
        ));
    }
}
