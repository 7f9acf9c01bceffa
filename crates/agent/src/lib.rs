//! The CGFM-Nav loop in one process (paper §II): simulated or real perception →
//! embeddings → scene graph → semantic-frontier field → decision → planner → actions,
//! across the subtasks of a lifelong episode. The graph persists across subtasks; the
//! field is rebuilt and the decision memory reset for each goal.
//!
//! The stage logic here is transport-free: plain structs fed with values through
//! `handle`/`tick`-shaped methods, so a later issue can put each stage in its own process.
//! The algorithms themselves live in `cgfm-core`; this crate must not reimplement them,
//! read files, talk to a bus, or know the simulator (the evaluation harness that runs it
//! on the simulator is `cgfm-eval`). The reasoner sits behind the [`Reasoner`] trait so that a
//! VLM reasoner can replace the built-in rule reasoner.

pub mod agent;
pub mod approach;
pub mod config;
pub mod facts;
pub mod field_tracker;
pub mod goal;
pub mod mapping;
pub mod memory;
pub mod nav;
pub mod navigator;
pub mod planner;
pub mod policy;
pub mod prune;
pub mod reasoner;

pub use agent::{Agent, AgentConfig, AgentError, AgentObservation, SubtaskLog};
pub use goal::{GoalFeature, GoalSpec, Modality};
pub use memory::{DecisionMemory, DecisionRecord, DestinationKind, VisitOutcome};
pub use nav::AgentAction;
pub use policy::Policy;
pub use reasoner::{Candidate, Decision, DecisionContext, Reasoner, RuleConfig, RuleReasoner};
