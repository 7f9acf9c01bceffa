//! Criterion benches of the core's per-cycle algorithms on the seeded synthetic house
//! (30 m × 30 m at 5 cm, 200 sources), each next to its baseline: full field rebuild vs
//! one local update, the field engine with its window cache vs without (goal switch,
//! grid growth), binary-heap vs bucket-queue Dijkstra, Dijkstra vs A*.
//! `cgfm bench core` measures the same functions as medians with JSON output.

// A bench is a measuring harness, not production code: a broken set-up should stop it.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::hint::black_box;

use cgfm_core::camera::PinholeIntrinsics;
use cgfm_core::field::{FieldConfig, FieldSource, SemanticField};
use cgfm_core::field_baseline;
use cgfm_core::frontier::{FrontierConfig, extract_frontiers};
use cgfm_core::geodesic::{geodesic_binary_heap, geodesic_from};
use cgfm_core::grid::UnknownCells;
use cgfm_core::mapping::{DepthFrame, DepthMapConfig, integrate_depth};
use cgfm_core::planner::{astar, nearest_passable};
use cgfm_core::scoring::{ScoringConfig, choose_explore_target};
use cgfm_core::synthetic::{HouseSpec, SyntheticHouse};
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};

fn benches(c: &mut Criterion) {
    let house = SyntheticHouse::generate(&HouseSpec::default());
    let truth = &house.truth;
    let mask = truth.traversable(0.18, UnknownCells::Blocked);
    let robot = truth
        .world_to_cell(house.robot_m.0, house.robot_m.1)
        .expect("robot inside the synthetic map");
    let sources = house.sources.clone();

    let mut group = c.benchmark_group("field");
    group.sample_size(10);
    group.bench_function("full_rebuild_200", |b| {
        b.iter(|| {
            let mut f = SemanticField::new(FieldConfig::default());
            f.rebuild(truth, black_box(&sources));
            f
        })
    });
    let mut field = SemanticField::new(FieldConfig::default());
    field.rebuild(truth, &sources);
    let mut k = 0usize;
    group.bench_function("local_update_one_node", |b| {
        b.iter(|| {
            let s = sources[(k * 37) % sources.len()];
            let dx = if (k / sources.len()).is_multiple_of(2) {
                0.5
            } else {
                0.0
            };
            k += 1;
            field.update_source(
                truth,
                FieldSource {
                    x_m: s.x_m + dx,
                    ..s
                },
            );
        })
    });
    // Relevance only (the node did not move): its window comes from the cache.
    let mut r = 0usize;
    group.bench_function("local_update_relevance_only", |b| {
        b.iter(|| {
            let s = sources[(r * 37) % sources.len()];
            let scale = if (r / sources.len()).is_multiple_of(2) {
                0.5
            } else {
                1.0
            };
            r += 1;
            field.update_source(
                truth,
                FieldSource {
                    relevance: s.relevance * scale,
                    ..s
                },
            );
        })
    });
    group.finish();

    // The window cache: a goal switch (same nodes, other relevances) on a warm cache vs
    // the engine before the cache, and a rebuild after the grid grew.
    let other_goal: Vec<FieldSource> = sources
        .iter()
        .enumerate()
        .map(|(i, s)| FieldSource {
            relevance: if i % 5 == 0 {
                0.0
            } else {
                sources[(i * 7 + 3) % sources.len()].relevance
            },
            ..*s
        })
        .collect();
    let mut group = c.benchmark_group("field_cache");
    group.sample_size(10);
    let mut warm = SemanticField::new(FieldConfig::default());
    warm.rebuild(truth, &sources);
    warm.rebuild(truth, &other_goal);
    let goals = [&sources, &other_goal];
    let mut g = 0usize;
    group.bench_function("goal_switch_warm_200", |b| {
        b.iter(|| {
            g += 1;
            warm.rebuild(truth, black_box(goals[g % 2]));
        })
    });
    group.bench_function("goal_switch_uncached_200 (baseline)", |b| {
        b.iter(|| {
            field_baseline::rebuild_values(&FieldConfig::default(), truth, black_box(&other_goal))
        })
    });
    let mut grown = truth.clone();
    let (x0, y0) = (grown.origin_x_m(), grown.origin_y_m());
    grown
        .grow_to_include(x0 - 1.0, y0 - 1.0, x0, y0, 0.0, 5.0)
        .expect("growth");
    group.bench_function("grid_growth_warm_200", |b| {
        b.iter_batched(
            || {
                let mut f = SemanticField::new(FieldConfig::default());
                f.rebuild(truth, &sources);
                f
            },
            |mut f| {
                f.sync(&grown, black_box(&sources));
                f
            },
            BatchSize::LargeInput,
        )
    });
    group.bench_function("grid_growth_cold_200 (baseline)", |b| {
        b.iter(|| {
            let mut f = SemanticField::new(FieldConfig::default());
            f.rebuild(&grown, black_box(&sources));
            f
        })
    });
    group.finish();

    let mut group = c.benchmark_group("geodesic");
    group.sample_size(20);
    group.bench_function("bucket_queue_whole_grid", |b| {
        b.iter(|| geodesic_from(&mask, black_box(robot)))
    });
    group.bench_function("binary_heap_whole_grid", |b| {
        b.iter(|| geodesic_binary_heap(&mask, black_box(robot)))
    });
    group.finish();

    let explored = &house.explored;
    let explored_mask = explored.traversable(0.18, UnknownCells::Blocked);
    let robot_dist = geodesic_from(&explored_mask, robot);
    let fc = FrontierConfig::default();
    let frontiers = extract_frontiers(explored, &explored_mask, &robot_dist, &fc);
    let mut explored_field = SemanticField::new(FieldConfig::default());
    explored_field.rebuild(explored, &sources);
    let mut group = c.benchmark_group("frontiers");
    group.sample_size(20);
    group.bench_function("extract", |b| {
        b.iter(|| extract_frontiers(explored, &explored_mask, &robot_dist, &fc))
    });
    group.bench_function("score_and_choose", |b| {
        b.iter(|| {
            choose_explore_target(
                explored,
                &explored_field,
                &explored_mask,
                &robot_dist,
                &frontiers,
                &ScoringConfig::default(),
            )
        })
    });
    group.finish();

    let res = truth.resolution_m();
    let corner = |x: f64, y: f64| {
        nearest_passable(
            &mask,
            truth.world_to_cell(x, y).expect("inside"),
            (1.0 / res) as u32,
        )
        .expect("traversable corner")
    };
    let (start, goal) = (corner(0.5, 0.5), corner(29.5, 29.5));
    let mut group = c.benchmark_group("planner");
    group.sample_size(20);
    group.bench_function("astar_corner_to_corner", |b| {
        b.iter(|| astar(&mask, black_box(start), goal))
    });
    group.bench_function("dijkstra_from_corner", |b| {
        b.iter(|| geodesic_from(&mask, black_box(start)))
    });
    group.finish();

    let k = PinholeIntrinsics::from_hfov(320, 240, 79f64.to_radians());
    let (pose, depth) = house.render_depth(
        &k,
        house.robot_m.0,
        house.robot_m.1,
        house.robot_yaw_rad,
        1.31,
    );
    let cfg = DepthMapConfig::default();
    let mut group = c.benchmark_group("mapping");
    group.sample_size(20);
    group.bench_function("depth_frame_320x240", |b| {
        b.iter_batched(
            || explored.clone(),
            |mut g| {
                integrate_depth(
                    &mut g,
                    &cfg,
                    DepthFrame {
                        intrinsics: &k,
                        t_world_camera: &pose,
                        depth_m: &depth,
                    },
                )
            },
            BatchSize::LargeInput,
        )
    });
    group.finish();
}

criterion_group!(core_benches, benches);
criterion_main!(core_benches);
