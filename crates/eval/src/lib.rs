//! The evaluation harness behind `cgfm eval`: runs `cgfm-agent`'s in-process loop on the
//! embedded simulator ([`runner`]), derives every run from one benchmark seed
//! ([`seeding`]), and turns the scored subtasks into tables and paired statistics
//! ([`report`], [`stats`]).
//!
//! It is the one place that sees both sides: the agent gets only what a robot would have
//! (frames, pose, detections, the goal); ground truth from the simulator is used for
//! scoring and pictures only. Nothing on the robot's side may depend on this crate.

pub mod report;
pub mod runner;
pub mod seeding;
pub mod stats;
