//! [`MissCounter`]: nodes the camera looks at and does not detect are spurious.
//!
//! A node is one detection's word that something is there. A false positive (a patch of
//! wall called "chair") or a duplicate that a better-fitting node now takes every
//! detection from is never seen again where it lies, although the camera looks there.
//! Each frame, a node that was not detected, whose centre lies well inside the image,
//! near enough, large enough to be detected and not hidden behind something nearer
//! (the depth at its pixel reaches it), counts a miss. A node with enough misses, and
//! more of them than `misses_per_observation` × its observations, leaves the graph:
//! "fuse 0 when the object is in view but not detected", as the instance navigators do.
//! Nodes with a verification record stay (their evidence is what reasoning acts on).

use std::collections::{BTreeMap, BTreeSet};

use cgfm_core::camera::PinholeIntrinsics;
use cgfm_core::graph::{NodeId, SceneGraph, SceneNode};
use nalgebra::Isometry3;

/// When an undetected node in view counts as missed, and when misses remove it.
#[derive(Clone, Debug, PartialEq)]
pub struct PruneConfig {
    /// The centre must project at least this fraction of the image size inside its edges
    /// (objects cut by the border are detected less often).
    pub border_fraction: f64,
    /// The centre must be nearer than this along the optical axis (the detector's
    /// useful range, inside its 6 m limit).
    pub max_range_m: f64,
    /// …and farther than this (too close, the object fills the view partly).
    pub min_range_m: f64,
    /// The node's box must cover at least this many pixels in the image…
    pub min_expected_px: f64,
    /// …its sides counted at least this long (a box from one face of an object is
    /// thin, the object is not).
    pub min_side_m: f64,
    /// Visible when the depth at the centre's pixel reaches the centre less this.
    pub occlusion_tolerance_m: f64,
    /// A node goes only after at least this many misses…
    pub min_misses: u32,
    /// …and more than this many misses per observation.
    pub misses_per_observation: f64,
    /// A node detected only once goes when this many frames have passed without a
    /// second detection, in view or not (a false positive or a confused label is rarely
    /// repeated; a real object is detected again when the robot comes near). `None`:
    /// only misses remove nodes.
    pub single_sighting_frames: Option<u64>,
}

impl Default for PruneConfig {
    fn default() -> Self {
        Self {
            border_fraction: 0.1,
            max_range_m: 4.5,
            min_range_m: 0.5,
            min_expected_px: 400.0,
            min_side_m: 0.25,
            occlusion_tolerance_m: 0.3,
            min_misses: 3,
            misses_per_observation: 2.0,
            single_sighting_frames: Some(30),
        }
    }
}

/// The camera of one frame, for visibility tests.
#[derive(Clone, Copy)]
pub struct FrameView<'a> {
    pub t_world_camera: &'a Isometry3<f64>,
    pub intrinsics: &'a PinholeIntrinsics,
    pub depth_m: &'a [f32],
}

impl FrameView<'_> {
    /// Whether `node` is in plain view: centre inside the image's inner part, within
    /// range, large enough, and not behind a nearer surface.
    pub fn shows(&self, node: &SceneNode, config: &PruneConfig) -> bool {
        let k = self.intrinsics;
        let p = self
            .t_world_camera
            .inverse_transform_point(&node.position_m);
        if !(p.z >= config.min_range_m && p.z <= config.max_range_m) {
            return false;
        }
        let (u, v) = (k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy);
        let (w, h) = (f64::from(k.width), f64::from(k.height));
        let (mu, mv) = (config.border_fraction * w, config.border_fraction * h);
        if !(u >= mu && u < w - mu && v >= mv && v < h - mv) {
            return false;
        }
        let e = node.extent_m.map(|v| v.max(config.min_side_m));
        let across = e.x.max(e.y);
        let expected_px = (k.fx * across / p.z) * (k.fy * e.z / p.z);
        if expected_px.is_nan() || expected_px < config.min_expected_px {
            return false;
        }
        let index = v as usize * k.width as usize + u as usize;
        match self.depth_m.get(index) {
            Some(&d) if d.is_finite() && d > 0.0 => {
                f64::from(d) >= p.z - config.occlusion_tolerance_m
            }
            _ => false,
        }
    }
}

/// Misses per node since it was last detected.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MissCounter {
    misses: BTreeMap<NodeId, u32>,
}

impl MissCounter {
    /// Counts frame `frame_seq`; returns the nodes to remove (in id order). `detected`
    /// are the nodes this frame's detections went to.
    pub fn observe(
        &mut self,
        graph: &SceneGraph,
        view: &FrameView<'_>,
        frame_seq: u64,
        detected: &BTreeSet<NodeId>,
        config: &PruneConfig,
    ) -> Vec<NodeId> {
        self.misses.retain(|id, _| graph.node(*id).is_some());
        let mut remove = Vec::new();
        for node in graph.nodes() {
            if detected.contains(&node.id) || !node.verification.is_empty() {
                continue;
            }
            let stale_single = config.single_sighting_frames.is_some_and(|frames| {
                node.observation_count <= 1 && frame_seq.saturating_sub(node.last_seen_seq) > frames
            });
            if stale_single {
                remove.push(node.id);
                continue;
            }
            if !view.shows(node, config) {
                continue;
            }
            let misses = self.misses.entry(node.id).or_insert(0);
            *misses += 1;
            if *misses >= config.min_misses
                && f64::from(*misses)
                    > config.misses_per_observation * f64::from(node.observation_count)
            {
                remove.push(node.id);
            }
        }
        for id in &remove {
            self.misses.remove(id);
        }
        remove
    }

    /// Misses counted for `id` (0 for an unknown node).
    pub fn misses(&self, id: NodeId) -> u32 {
        self.misses.get(&id).copied().unwrap_or(0)
    }

    pub fn clear(&mut self) {
        self.misses.clear();
    }
}

#[cfg(test)]
mod tests {
    use cgfm_core::camera::t_world_camera;
    use cgfm_core::detection::{Detection, ObservationView};
    use cgfm_core::graph::GraphConfig;
    use nalgebra::{Point3, Vector3};

    use super::*;

    const W: u32 = 160;
    const H: u32 = 120;

    fn camera() -> (Isometry3<f64>, PinholeIntrinsics) {
        // At the origin, 1.3 m up, looking along +x.
        (
            t_world_camera(0.0, 0.0, 0.0, 1.3),
            PinholeIntrinsics::from_hfov(W, H, 79f64.to_radians()),
        )
    }

    fn graph_with(at: Point3<f64>, extent: Vector3<f64>) -> (SceneGraph, NodeId) {
        let mut graph = SceneGraph::new();
        let det = Detection {
            category: "chair".into(),
            attributes: vec![],
            score: 0.9,
            centroid_world: at,
            extent_world_m: extent,
            feature: vec![1.0, 0.0],
            view: ObservationView {
                frame_seq: 0,
                t_world_camera: t_world_camera(0.0, 0.0, 0.0, 1.3),
                bbox_px: [0, 0, 1, 1],
                quality: 1.0,
                crop: None,
            },
        };
        let r = graph.integrate(&GraphConfig::default(), 0, &[det]);
        (graph, r.assigned[0])
    }

    fn view_of<'a>(
        cam: &'a Isometry3<f64>,
        k: &'a PinholeIntrinsics,
        depth_m: &'a [f32],
    ) -> FrameView<'a> {
        FrameView {
            t_world_camera: cam,
            intrinsics: k,
            depth_m,
        }
    }

    /// A detection of `node` again, as in frame `seq`.
    fn redetection(node: &SceneNode, seq: u64) -> Detection {
        let mut view = node.views[0].clone();
        view.frame_seq = seq;
        Detection {
            category: node.category.clone(),
            attributes: vec![],
            score: 0.9,
            centroid_world: node.position_m,
            extent_world_m: node.extent_m,
            feature: node.feature.clone(),
            view,
        }
    }

    fn depth(value: f32) -> Vec<f32> {
        vec![value; (W * H) as usize]
    }

    #[test]
    fn a_node_in_plain_view_and_never_detected_goes_after_enough_misses() {
        let (cam, k) = camera();
        let (graph, id) = graph_with(Point3::new(3.0, 0.0, 1.3), Vector3::new(0.6, 0.6, 0.8));
        // A wall 5 m away: the node at 3 m is not hidden.
        let d = depth(5.0);
        let view = view_of(&cam, &k, &d);
        let config = PruneConfig::default();
        assert!(view.shows(graph.node(id).unwrap(), &config));
        let mut counter = MissCounter::default();
        let none = BTreeSet::new();
        assert!(counter.observe(&graph, &view, 0, &none, &config).is_empty());
        assert!(counter.observe(&graph, &view, 0, &none, &config).is_empty());
        assert_eq!(counter.misses(id), 2);
        assert_eq!(counter.observe(&graph, &view, 0, &none, &config), vec![id]);
    }

    #[test]
    fn detected_hidden_small_far_or_off_image_nodes_count_no_miss() {
        let (cam, k) = camera();
        let config = PruneConfig::default();
        let (graph, id) = graph_with(Point3::new(3.0, 0.0, 1.3), Vector3::new(0.6, 0.6, 0.8));
        let node = graph.node(id).unwrap();
        let show = |d: &[f32], n: &SceneNode| view_of(&cam, &k, d).shows(n, &config);
        // Behind a surface 1 m away: hidden.
        assert!(!show(&depth(1.0), node));
        // No depth reading at its pixel: no evidence.
        assert!(!show(&depth(0.0), node));
        assert!(!show(&depth(f32::NAN), node));
        // Detected this frame: no miss.
        let d = depth(5.0);
        let view = view_of(&cam, &k, &d);
        let mut counter = MissCounter::default();
        let detected = BTreeSet::from([id]);
        for _ in 0..5 {
            assert!(
                counter
                    .observe(&graph, &view, 0, &detected, &config)
                    .is_empty()
            );
        }
        assert_eq!(counter.misses(id), 0);
        // Too small at this range (a 5 cm box at 4 m), or beyond the range, or behind
        // the camera, or off to the side.
        let (small, s) = graph_with(Point3::new(4.0, 0.0, 1.3), Vector3::new(0.05, 0.05, 0.05));
        assert!(!show(&d, small.node(s).unwrap()));
        let (far, f) = graph_with(Point3::new(6.0, 0.0, 1.3), Vector3::new(1.0, 1.0, 1.0));
        assert!(!show(&d, far.node(f).unwrap()));
        let (behind, b) = graph_with(Point3::new(-3.0, 0.0, 1.3), Vector3::new(1.0, 1.0, 1.0));
        assert!(!show(&d, behind.node(b).unwrap()));
        let (side, e) = graph_with(Point3::new(2.0, 2.5, 1.3), Vector3::new(1.0, 1.0, 1.0));
        assert!(!show(&d, side.node(e).unwrap()));
    }

    #[test]
    fn a_node_with_a_verification_record_is_never_counted() {
        use cgfm_core::graph::{GoalId, VerificationOutcome, ViewFeedback};
        let (cam, k) = camera();
        let config = PruneConfig::default();
        let (mut graph, id) = graph_with(Point3::new(3.0, 0.0, 1.3), Vector3::new(0.6, 0.6, 0.8));
        graph
            .record_verification(
                &GraphConfig::default(),
                id,
                GoalId(1),
                ViewFeedback {
                    pose_m_rad: [0.0, 0.0, 0.0],
                    outcome: VerificationOutcome::NoUncertain,
                    note: String::new(),
                },
            )
            .unwrap();
        let d = depth(5.0);
        let view = view_of(&cam, &k, &d);
        let mut counter = MissCounter::default();
        for _ in 0..10 {
            assert!(
                counter
                    .observe(&graph, &view, 0, &BTreeSet::new(), &config)
                    .is_empty()
            );
        }
        assert_eq!(counter.misses(id), 0);
    }

    #[test]
    fn a_single_sighting_expires_out_of_view_and_a_second_one_keeps_the_node() {
        let (cam, k) = camera();
        let config = PruneConfig {
            single_sighting_frames: Some(20),
            ..PruneConfig::default()
        };
        // Out of view (behind the camera): misses never count, but age does.
        let (mut graph, id) = graph_with(Point3::new(-3.0, 0.0, 1.3), Vector3::new(0.6, 0.6, 0.8));
        let d = depth(5.0);
        let view = view_of(&cam, &k, &d);
        let mut counter = MissCounter::default();
        let none = BTreeSet::new();
        assert!(
            counter
                .observe(&graph, &view, 20, &none, &config)
                .is_empty()
        );
        assert_eq!(counter.observe(&graph, &view, 21, &none, &config), vec![id]);
        // Seen a second time: it stays however old.
        let again = redetection(graph.node(id).unwrap(), 1);
        graph.integrate(&GraphConfig::default(), 1, &[again]);
        assert_eq!(graph.node(id).unwrap().observation_count, 2);
        assert!(
            counter
                .observe(&graph, &view, 500, &none, &config)
                .is_empty()
        );
    }

    #[test]
    fn an_often_detected_node_survives_occasional_misses() {
        let (cam, k) = camera();
        let config = PruneConfig::default();
        let (mut graph, id) = graph_with(Point3::new(3.0, 0.0, 1.3), Vector3::new(0.6, 0.6, 0.8));
        // Seen four times in all.
        for seq in 1..4 {
            let det = redetection(graph.node(id).unwrap(), seq);
            let r = graph.integrate(&GraphConfig::default(), seq, &[det]);
            assert_eq!(r.assigned, vec![id]);
        }
        assert_eq!(graph.node(id).unwrap().observation_count, 4);
        let d = depth(5.0);
        let view = view_of(&cam, &k, &d);
        let mut counter = MissCounter::default();
        let none = BTreeSet::new();
        for _ in 0..8 {
            assert!(counter.observe(&graph, &view, 0, &none, &config).is_empty());
        }
        // The ninth miss is more than two per observation.
        assert_eq!(counter.observe(&graph, &view, 0, &none, &config), vec![id]);
    }
}
