//! The agent on the simulator across the subtasks of a lifelong episode: the graph
//! persists, the decision memory is reset per subtask, a node rejected for a goal is never
//! chosen again for it, and a run is deterministic per seed.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

mod support;

use std::sync::Arc;

use cgfm_agent::memory::{DestinationKind, VisitOutcome};
use cgfm_agent::{Agent, AgentAction, AgentObservation, GoalSpec, Policy, RuleReasoner};
use cgfm_core::graph::GoalId;
use cgfm_eval::runner::{RunConfig, image_goal_detections, run_episode};
use cgfm_sim::body::Action;
use cgfm_sim::{GoalSpec as SimGoal, Simulator, StepEvent};

fn agent_goal(
    scene: &cgfm_sim::scene::Scene,
    episode: &cgfm_sim::episode::Episode,
    i: usize,
    goal: &SimGoal,
) -> GoalSpec {
    match goal {
        SimGoal::Category(c) => GoalSpec::Category {
            category: c.clone(),
        },
        SimGoal::Description(d) => GoalSpec::Language {
            description: d.clone(),
        },
        SimGoal::Image(_) => {
            let (detections, width_px, height_px) =
                image_goal_detections(scene, episode, i, &support::small_sim_config())
                    .expect("goal picture");
            GoalSpec::Image {
                detections,
                width_px,
                height_px,
            }
        }
    }
}

fn sim_action(a: AgentAction) -> Action {
    match a {
        AgentAction::MoveForward => Action::MoveForward,
        AgentAction::TurnLeft => Action::TurnLeft,
        AgentAction::TurnRight => Action::TurnRight,
        AgentAction::Stop => Action::Stop,
    }
}

#[test]
fn graph_persists_memory_resets_and_rejected_nodes_stay_rejected() {
    // Seed 2's five subtasks reject nodes (checked at the end): most short episodes
    // reject none and would check nothing.
    let n = 5;
    let (scene, episode) = support::house_and_episode(2, n, 200);
    let mut sim = Simulator::new(scene.clone(), support::small_sim_config()).expect("sim");
    sim.start_episode(episode.clone()).expect("start");
    let mut agent = Agent::new(
        Default::default(),
        Policy::Cgfm,
        support::embedder(),
        Box::new(RuleReasoner::default()),
    );
    let first = sim.goal().expect("goal");
    agent
        .begin_subtask(GoalId(0), agent_goal(&scene, &episode, 0, &first))
        .expect("begin");
    let mut subtask = 0usize;
    let mut ended = 0;
    let mut rejections_checked = 0usize;
    // Nodes rejected in this subtask as of the previous frame.
    let mut rejected: Vec<u64> = Vec::new();
    loop {
        let obs = sim.observe();
        let action = agent
            .handle(&AgentObservation {
                frame_seq: obs.frame_seq,
                x_m: obs.pose.x_m,
                y_m: obs.pose.y_m,
                yaw_rad: obs.pose.yaw_rad,
                t_world_camera: &obs.t_world_camera,
                intrinsics: &obs.intrinsics,
                depth_m: &obs.image.depth_m,
                detections: &obs.detections,
            })
            .expect("handle");
        // Reasoning's verdicts reach the graph with the next frame: the nodes rejected
        // before this frame now carry the rejection.
        for id in &rejected {
            if let Some(node) = agent.graph().node(cgfm_core::graph::NodeId(*id)) {
                assert!(
                    node.is_rejected_for(GoalId(subtask as u64)),
                    "node {id}'s rejection is not stored in the node"
                );
                rejections_checked += 1;
            }
        }
        // A node rejected for this goal is never the destination of a later decision.
        let records = agent.memory().records();
        for (i, r) in records.iter().enumerate() {
            if r.outcome == VisitOutcome::Rejected {
                assert_eq!(r.kind, DestinationKind::Object, "only objects are rejected");
                assert!(
                    records[i + 1..]
                        .iter()
                        .all(|later| later.node_id != r.node_id),
                    "node {:?} chosen again after its rejection: {records:?}",
                    r.node_id
                );
                let id = r.node_id.expect("an object has a node");
                if !rejected.contains(&id) {
                    rejected.push(id);
                }
            }
        }
        let StepEvent::SubtaskEnded { next_goal, .. } = sim.act(sim_action(action)).expect("act")
        else {
            continue;
        };
        ended += 1;
        let Some(next) = next_goal else {
            break;
        };
        let nodes_before = agent.graph().node_count();
        let memory_before = agent.memory().len();
        assert!(
            nodes_before > 0,
            "the agent saw objects in subtask {subtask}"
        );
        assert!(
            memory_before > 0,
            "the agent decided something in subtask {subtask}"
        );
        subtask += 1;
        rejected.clear();
        agent
            .begin_subtask(
                GoalId(subtask as u64),
                agent_goal(&scene, &episode, subtask, &next),
            )
            .expect("begin");
        assert_eq!(
            agent.graph().node_count(),
            nodes_before,
            "graph kept across subtasks"
        );
        assert!(
            agent.memory().is_empty(),
            "decision memory reset per subtask"
        );
    }
    assert_eq!(ended, n);
    // The property above holds vacuously without a rejection: this episode has some.
    assert!(
        rejections_checked > 0,
        "no node was rejected in this episode, so nothing above was checked"
    );
}

#[test]
fn evaluation_is_deterministic_per_seed() {
    let (scene, episode) = support::house_and_episode(5, 2, 50);
    let embedder = support::embedder();
    let config = RunConfig {
        sim: support::small_sim_config(),
        ..RunConfig::default()
    };
    let run = || {
        run_episode(
            &scene,
            &episode,
            Policy::Cgfm,
            &Arc::clone(&embedder),
            &config,
            false,
        )
        .expect("episode")
        .into_iter()
        .map(|r| r.outcome)
        .collect::<Vec<_>>()
    };
    let first = run();
    let second = run();
    assert_eq!(first.len(), 2);
    assert_eq!(first, second);
}
