//! Short-term decision memory D_t^(k) (paper §II-C2): an ordered log of the decisions of
//! the current subtask, compressed into "visited / rejected" lines before a reasoner sees
//! it. It is reset at every new subtask; verification outcomes live in the graph nodes.

use serde::{Deserialize, Serialize};

/// What a decision sent the agent to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DestinationKind {
    Object,
    Image,
    Frontier,
    SemanticPeak,
}

/// How a visit to a candidate ended, as the memory records it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum VisitOutcome {
    /// Still travelling or not verified yet.
    Pending,
    Verified,
    Deferred,
    Rejected,
    Unreachable,
}

/// One line of the log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DecisionRecord {
    pub cycle: u32,
    pub kind: DestinationKind,
    /// Graph node of an object / image decision.
    pub node_id: Option<u64>,
    pub category: Option<String>,
    /// A short reason, e.g. "relevance 0.41 above 0.20".
    pub excerpt: String,
    pub outcome: VisitOutcome,
}

/// The ordered log for one subtask.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DecisionMemory {
    records: Vec<DecisionRecord>,
}

impl DecisionMemory {
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets everything: called when a new subtask starts (§II-A).
    pub fn reset(&mut self) {
        self.records.clear();
    }

    pub fn push(&mut self, record: DecisionRecord) {
        self.records.push(record);
    }

    pub fn records(&self) -> &[DecisionRecord] {
        &self.records
    }

    pub fn len(&self) -> usize {
        self.records.len()
    }

    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    /// Sets the outcome of the most recent decision about `node_id`.
    pub fn set_outcome(&mut self, node_id: u64, outcome: VisitOutcome) {
        if let Some(record) = self
            .records
            .iter_mut()
            .rev()
            .find(|r| r.node_id == Some(node_id))
        {
            record.outcome = outcome;
        }
    }

    /// Sets the outcome of the most recent decision, whatever it was.
    pub fn set_last_outcome(&mut self, outcome: VisitOutcome) {
        if let Some(record) = self.records.last_mut() {
            record.outcome = outcome;
        }
    }

    /// How often this subtask already went to `node_id` (any outcome).
    pub fn visits_of(&self, node_id: u64) -> u32 {
        self.records
            .iter()
            .filter(|r| r.node_id == Some(node_id))
            .count() as u32
    }

    /// Whether `node_id` is ruled out at decision `cycle`: rejected in this subtask, or
    /// found unreachable fewer than `unreachable_retry` decisions ago (ever, with `None`).
    pub fn ruled_out_at(&self, node_id: u64, cycle: u32, unreachable_retry: Option<u32>) -> bool {
        self.records.iter().any(|r| {
            r.node_id == Some(node_id)
                && match r.outcome {
                    VisitOutcome::Rejected => true,
                    VisitOutcome::Unreachable => {
                        unreachable_retry.is_none_or(|k| cycle.saturating_sub(r.cycle) < k)
                    }
                    _ => false,
                }
        })
    }

    /// Whether `node_id` was rejected or found unreachable in this subtask.
    pub fn ruled_out(&self, node_id: u64) -> bool {
        self.records.iter().any(|r| {
            r.node_id == Some(node_id)
                && matches!(
                    r.outcome,
                    VisitOutcome::Rejected | VisitOutcome::Unreachable
                )
        })
    }

    /// The compressed form handed to a reasoner's prompt: one line per candidate node,
    /// its category and its last outcome, plus a count of exploration moves.
    pub fn compressed(&self) -> Vec<String> {
        let mut lines: Vec<(u64, String)> = Vec::new();
        for record in &self.records {
            let Some(node_id) = record.node_id else {
                continue;
            };
            let verb = match record.outcome {
                VisitOutcome::Pending => "visiting",
                VisitOutcome::Verified => "verified",
                VisitOutcome::Deferred => "visited, uncertain",
                VisitOutcome::Rejected => "rejected",
                VisitOutcome::Unreachable => "unreachable",
            };
            let line = format!(
                "node {node_id} ({}): {verb}",
                record.category.as_deref().unwrap_or("object")
            );
            match lines.iter_mut().find(|(id, _)| *id == node_id) {
                Some(entry) => entry.1 = line,
                None => lines.push((node_id, line)),
            }
        }
        let explored = self
            .records
            .iter()
            .filter(|r| {
                matches!(
                    r.kind,
                    DestinationKind::Frontier | DestinationKind::SemanticPeak
                )
            })
            .count();
        let mut out: Vec<String> = lines.into_iter().map(|(_, l)| l).collect();
        if explored > 0 {
            out.push(format!("explored {explored} frontier(s) or region(s)"));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn object(cycle: u32, node_id: u64, outcome: VisitOutcome) -> DecisionRecord {
        DecisionRecord {
            cycle,
            kind: DestinationKind::Object,
            node_id: Some(node_id),
            category: Some("mug".into()),
            excerpt: String::new(),
            outcome,
        }
    }

    #[test]
    fn compression_keeps_the_last_outcome_per_node() {
        let mut memory = DecisionMemory::new();
        memory.push(object(1, 7, VisitOutcome::Deferred));
        memory.push(DecisionRecord {
            cycle: 2,
            kind: DestinationKind::Frontier,
            node_id: None,
            category: None,
            excerpt: String::new(),
            outcome: VisitOutcome::Pending,
        });
        memory.push(object(3, 7, VisitOutcome::Pending));
        memory.set_outcome(7, VisitOutcome::Rejected);
        assert_eq!(
            memory.compressed(),
            vec![
                "node 7 (mug): rejected".to_owned(),
                "explored 1 frontier(s) or region(s)".to_owned()
            ]
        );
        assert!(memory.ruled_out(7));
        assert_eq!(memory.visits_of(7), 2);
        memory.reset();
        assert!(memory.is_empty() && !memory.ruled_out(7));
    }

    #[test]
    fn an_unreachable_node_comes_back_after_the_retry_delay_and_a_rejected_one_never() {
        let mut memory = DecisionMemory::new();
        memory.push(object(4, 7, VisitOutcome::Unreachable));
        memory.push(object(4, 8, VisitOutcome::Rejected));
        assert!(memory.ruled_out_at(7, 100, None));
        assert!(memory.ruled_out_at(7, 13, Some(10)));
        assert!(!memory.ruled_out_at(7, 14, Some(10)));
        assert!(memory.ruled_out_at(8, 100, Some(10)));
        assert!(!memory.ruled_out_at(9, 100, None));
    }
}
