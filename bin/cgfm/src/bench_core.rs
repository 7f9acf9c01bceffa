//! `cgfm bench core [--json FILE]`: times the core's per-cycle algorithms on the seeded
//! synthetic 30 m × 30 m house at 5 cm with 200 object sources, each as the median of
//! repeated runs on one core, next to a baseline measured in the same run (full field
//! rebuild vs local update, the field engine before the window cache vs the cached one,
//! binary-heap vs bucket-queue Dijkstra, Dijkstra vs A*).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use cgfm_core::camera::PinholeIntrinsics;
use cgfm_core::field::{FieldConfig, FieldSource, SemanticField};
use cgfm_core::field_baseline;
use cgfm_core::frontier::{FrontierConfig, extract_frontiers};
use cgfm_core::geodesic::{geodesic_binary_heap, geodesic_from};
use cgfm_core::grid::{OccupancyGrid, UnknownCells};
use cgfm_core::mapping::{DepthFrame, DepthMapConfig, integrate_depth};
use cgfm_core::planner::{astar, nearest_passable, path_from_distance};
use cgfm_core::scoring::{ExploreTarget, ScoringConfig, choose_explore_target};
use cgfm_core::synthetic::{HouseSpec, SyntheticHouse};
use serde_json::json;

const ROBOT_RADIUS_M: f64 = 0.18;

#[derive(clap::Args)]
pub struct Args {
    /// Write the results as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Repetitions per measurement (the median is reported).
    #[arg(long, default_value_t = 15)]
    repeats: usize,
    /// Seed of the synthetic house.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Number of object sources in the field.
    #[arg(long, default_value_t = 200)]
    nodes: usize,
}

/// Median wall time in ms of `repeats` runs of `run`, each after an untimed `setup`.
fn median_ms<S, T>(
    repeats: usize,
    mut setup: impl FnMut() -> S,
    mut run: impl FnMut(S) -> T,
) -> f64 {
    let mut times: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let input = setup();
            let start = Instant::now();
            let out = run(input);
            let elapsed = start.elapsed().as_secs_f64() * 1e3;
            std::hint::black_box(out);
            elapsed
        })
        .collect();
    times.sort_by(f64::total_cmp);
    cgfm_core::quantile::nearest_rank(&times, 0.5).unwrap_or(f64::NAN)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.repeats == 0 {
        bail!("--repeats must be at least 1");
    }
    if cfg!(debug_assertions) {
        eprintln!("warning: debug build; build with --release for meaningful numbers");
    }
    let spec = HouseSpec {
        seed: args.seed,
        sources: args.nodes,
        ..HouseSpec::default()
    };
    let house = SyntheticHouse::generate(&spec);
    let truth = &house.truth;
    let res = truth.resolution_m();
    let mask = truth.traversable(ROBOT_RADIUS_M, UnknownCells::Blocked);
    let robot = truth
        .world_to_cell(house.robot_m.0, house.robot_m.1)
        .context("robot outside the synthetic map")?;
    let field_config = FieldConfig::default();
    let sources = house.sources.clone();
    let n = args.repeats;

    // Field: full rebuild from a cold cache (every geodesic window computed), the same
    // with the engine before the window cache (baseline), a goal switch on a warm cache,
    // and one node moved (local update).
    let field_full_ms = median_ms(
        n.min(9),
        || (),
        |()| {
            let mut f = SemanticField::new(field_config.clone());
            f.rebuild(truth, &sources);
            f
        },
    );
    let field_full_uncached_ms = median_ms(
        n.min(9),
        || (),
        |()| field_baseline::rebuild_values(&field_config, truth, &sources),
    );
    // Another goal: the same nodes with other relevances (a deterministic shuffle of the
    // levels, some zero), as a goal switch brings.
    let other_goal: Vec<FieldSource> = sources
        .iter()
        .enumerate()
        .map(|(i, s)| FieldSource {
            relevance: sources
                .get((i * 7 + 3) % sources.len())
                .map_or(0.0, |o| if i % 5 == 0 { 0.0 } else { o.relevance }),
            ..*s
        })
        .collect();
    let mut field = SemanticField::new(field_config.clone());
    field.rebuild(truth, &sources);
    let misses_warm = field.cache_stats().misses;
    let goals = [&other_goal, &sources];
    let mut switch = 0usize;
    let field_goal_switch_ms = median_ms(
        n,
        || {
            switch += 1;
            goals[switch % 2]
        },
        |goal| field.rebuild(truth, goal),
    );
    let goal_switch_geodesics = field.cache_stats().misses - misses_warm;
    let field_goal_switch_uncached_ms = median_ms(
        n.min(9),
        || (),
        |()| field_baseline::rebuild_values(&field_config, truth, &other_goal),
    );
    // The warm switch gives the bits of a cold rebuild and of the old engine.
    field.rebuild(truth, &other_goal);
    let mut cold = SemanticField::new(field_config.clone());
    cold.rebuild(truth, &other_goal);
    let uncached = field_baseline::rebuild_values(&field_config, truth, &other_goal);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let goal_switch_equals_cold =
        bits(field.values()) == bits(cold.values()) && bits(cold.values()) == bits(&uncached);
    field.rebuild(truth, &sources);
    let field_cache_mb = field.cache_bytes() as f64 / (1024.0 * 1024.0);
    let cache = field.cache_stats();
    let mut moves = 0usize;
    let local_repeats = (n * 4).max(31);
    let field_local_ms = {
        let mut times = Vec::with_capacity(local_repeats);
        for k in 0..local_repeats {
            // Move a different node each time by 0.5 m (and back on the next visit).
            let i = (k * 37) % sources.len().max(1);
            let Some(s) = sources.get(i) else { break };
            let dx = if (k / sources.len().max(1)).is_multiple_of(2) {
                0.5
            } else {
                0.0
            };
            let moved = FieldSource {
                x_m: s.x_m + dx,
                ..*s
            };
            let start = Instant::now();
            field.update_source(truth, moved);
            times.push(start.elapsed().as_secs_f64() * 1e3);
            moves += 1;
        }
        times.sort_by(f64::total_cmp);
        times.get(times.len() / 2).copied().unwrap_or(f64::NAN)
    };
    // The local path must agree with a rebuild of the same sources.
    let current: Vec<FieldSource> = field.sources().copied().collect();
    let mut check = SemanticField::new(field_config.clone());
    check.rebuild(truth, &current);
    let local_equals_full = check.values() == field.values();

    // Geodesics: bucket queue vs textbook binary heap.
    let geodesic_ms = median_ms(n, || (), |()| geodesic_from(&mask, robot));
    let geodesic_heap_ms = median_ms(n.min(9), || (), |()| geodesic_binary_heap(&mask, robot));

    // Frontiers and scoring on the partially explored map.
    let explored = &house.explored;
    let explored_mask = explored.traversable(ROBOT_RADIUS_M, UnknownCells::Blocked);
    let robot_dist = geodesic_from(&explored_mask, robot);
    let frontier_config = FrontierConfig::default();
    let frontiers_ms = median_ms(
        n,
        || (),
        |()| extract_frontiers(explored, &explored_mask, &robot_dist, &frontier_config),
    );
    let frontiers = extract_frontiers(explored, &explored_mask, &robot_dist, &frontier_config);
    let mut explored_field = SemanticField::new(field_config.clone());
    explored_field.rebuild(explored, &sources);
    let scoring = ScoringConfig::default();
    let frontier_scoring_ms = median_ms(
        n,
        || (),
        |()| {
            choose_explore_target(
                explored,
                &explored_field,
                &explored_mask,
                &robot_dist,
                &frontiers,
                &scoring,
            )
        },
    );

    // A* corner to corner vs Dijkstra from the start.
    let corner = |x: f64, y: f64| {
        truth
            .world_to_cell(x, y)
            .and_then(|c| nearest_passable(&mask, c, (1.0 / res) as u32))
    };
    let start = corner(0.5, 0.5).context("no traversable cell near the first corner")?;
    let goal = corner(spec.side_m - 0.5, spec.side_m - 0.5)
        .context("no traversable cell near the far corner")?;
    let path = astar(&mask, start, goal).context("corner-to-corner path")?;
    let astar_ms = median_ms(n, || (), |()| astar(&mask, start, goal));
    let astar_dijkstra_ms = median_ms(n.min(9), || (), |()| geodesic_from(&mask, start));

    // One 320 × 240 depth frame into the explored map.
    let k = PinholeIntrinsics::from_hfov(320, 240, 79f64.to_radians());
    let (pose, depth) = house.render_depth(
        &k,
        house.robot_m.0,
        house.robot_m.1,
        house.robot_yaw_rad,
        1.31,
    );
    let depth_config = DepthMapConfig::default();
    let frame = DepthFrame {
        intrinsics: &k,
        t_world_camera: &pose,
        depth_m: &depth,
    };
    let map_update_ms = median_ms(
        n,
        || explored.clone(),
        |mut g: OccupancyGrid| integrate_depth(&mut g, &depth_config, frame),
    );
    let mut after = explored.clone();
    let report = integrate_depth(&mut after, &depth_config, frame)
        .context("integrating the benchmark frame")?;

    // A whole non-VLM decision cycle on one state: map update, inflation of the changed
    // region, one local field update, robot geodesic, frontiers, scoring, and the path to
    // the chosen target (walked down the robot's geodesic instead of a separate A*).
    let moved = FieldSource {
        x_m: sources.first().map_or(0.0, |s| s.x_m + 0.5),
        ..sources.first().copied().context("no sources")?
    };
    let mut cycle_target = String::new();
    let decision_cycle_ms = median_ms(
        n.min(9),
        || {
            (
                explored.clone(),
                explored_mask.clone(),
                explored_field.clone(),
            )
        },
        |(mut g, mut m, mut f)| -> anyhow::Result<()> {
            let r = integrate_depth(&mut g, &depth_config, frame)?;
            m.update_region(&g, r.changed);
            f.update_source(&g, moved);
            let d = geodesic_from(&m, robot);
            let fr = extract_frontiers(&g, &m, &d, &frontier_config);
            let (_, target) = choose_explore_target(&g, &f, &m, &d, &fr, &scoring);
            let goal = match target {
                ExploreTarget::Frontier { waypoint, .. } => Some(waypoint),
                ExploreTarget::SemanticPeak { cell, .. } => Some(cell),
                ExploreTarget::NothingLeft => None,
            };
            cycle_target = format!("{target:?}");
            if let Some(goal) = goal {
                // Dijkstra reuse: the robot's geodesic is already there.
                path_from_distance(&m, &d, goal)?;
            }
            Ok(())
        },
    );
    // Recomputing every source whose wave reaches the frame's changed region (what the
    // field stage does after a map update), for reference.
    let field_region_refresh_ms = median_ms(
        n.min(9),
        || explored_field.clone(),
        |mut f: SemanticField| f.refresh_region(&after, report.changed),
    );
    let mut refreshed = explored_field.clone();
    let refreshed_sources = refreshed.refresh_region(&after, report.changed);

    let field_ratio = field_full_ms / field_local_ms;
    let rows: Vec<(&str, f64, &str, Option<bool>)> = vec![
        (
            "field_full_ms",
            field_full_ms,
            "≤ 20",
            Some(field_full_ms <= 20.0),
        ),
        (
            "field_full_uncached_ms (baseline)",
            field_full_uncached_ms,
            "",
            None,
        ),
        (
            "field_goal_switch_ms",
            field_goal_switch_ms,
            "≤ 5",
            Some(field_goal_switch_ms <= 5.0),
        ),
        (
            "field_goal_switch_uncached_ms (baseline)",
            field_goal_switch_uncached_ms,
            "",
            None,
        ),
        (
            "field_local_ms",
            field_local_ms,
            "≤ 0.3",
            Some(field_local_ms <= 0.3),
        ),
        (
            "field_cache_mb",
            field_cache_mb,
            "≤ 64",
            Some(field_cache_mb <= 64.0),
        ),
        (
            "field_ratio",
            field_ratio,
            "≥ 50",
            Some(field_ratio >= 50.0),
        ),
        ("geodesic_ms", geodesic_ms, "", None),
        ("geodesic_heap_ms (baseline)", geodesic_heap_ms, "", None),
        ("frontiers_ms", frontiers_ms, "", None),
        ("frontier_scoring_ms", frontier_scoring_ms, "", None),
        ("astar_ms", astar_ms, "", None),
        ("astar_dijkstra_ms (baseline)", astar_dijkstra_ms, "", None),
        ("map_update_ms", map_update_ms, "", None),
        (
            "decision_cycle_ms",
            decision_cycle_ms,
            "≤ 20",
            Some(decision_cycle_ms <= 20.0),
        ),
        ("field_region_refresh_ms", field_region_refresh_ms, "", None),
    ];
    println!(
        "cgfm bench core: {} x {} cells at {res} m, {} sources, {} frontiers, path {:.2} m, median of {n} (local: {moves})",
        truth.width(),
        truth.height(),
        sources.len(),
        frontiers.len(),
        path.length_m,
    );
    println!(
        "{:<40} {:>10}  {:>7}  status",
        "measurement", "value", "target"
    );
    for (name, value, target, ok) in &rows {
        let status = match ok {
            Some(true) => "met",
            Some(false) => "MISSED",
            None => "",
        };
        println!("{name:<40} {value:>10.3}  {target:>7}  {status}");
    }
    println!("local update == full rebuild: {local_equals_full}");
    println!(
        "goal switch on a warm cache == cold rebuild == uncached engine: {goal_switch_equals_cold}; geodesics computed by {n} goal switches: {goal_switch_geodesics}"
    );
    println!(
        "window cache: {} windows, {:.2} MiB (cap {:.0} MiB), {} hits, {} misses, {} evictions",
        cache.entries,
        field_cache_mb,
        cache.cap_bytes as f64 / (1024.0 * 1024.0),
        cache.hits,
        cache.misses,
        cache.evictions
    );
    println!(
        "frame: {} valid px, {} skipped, {} cells changed; refresh touched {refreshed_sources} sources",
        report.valid_pixels,
        report.skipped(),
        report.changed.area_cells()
    );
    if let Some(path_out) = &args.json {
        let value = json!({
            "field_full_ms": field_full_ms,
            "field_goal_switch_ms": field_goal_switch_ms,
            "field_cache_mb": field_cache_mb,
            "field_local_ms": field_local_ms,
            "field_ratio": field_ratio,
            "geodesic_ms": geodesic_ms,
            "frontiers_ms": frontiers_ms,
            "frontier_scoring_ms": frontier_scoring_ms,
            "astar_ms": astar_ms,
            "map_update_ms": map_update_ms,
            "decision_cycle_ms": decision_cycle_ms,
            "baselines": {
                "geodesic_heap_ms": geodesic_heap_ms,
                "astar_dijkstra_ms": astar_dijkstra_ms,
                "field_full_uncached_ms": field_full_uncached_ms,
                "field_goal_switch_uncached_ms": field_goal_switch_uncached_ms,
            },
            "goal_switch_equals_cold": goal_switch_equals_cold,
            "goal_switch_geodesics": goal_switch_geodesics,
            "field_cache": {
                "windows": cache.entries,
                "bytes": cache.bytes,
                "cap_bytes": cache.cap_bytes,
                "hits": cache.hits,
                "misses": cache.misses,
                "evictions": cache.evictions,
            },
            "field_region_refresh_ms": field_region_refresh_ms,
            "local_equals_full": local_equals_full,
            "case": {
                "seed": args.seed,
                "width": truth.width(),
                "height": truth.height(),
                "resolution_m": res,
                "sources": sources.len(),
                "frontiers": frontiers.len(),
                "astar_path_m": path.length_m,
                "repeats": n,
                "local_moves": moves,
                "depth_frame": [k.width, k.height],
                "cycle_target": cycle_target,
                "release_build": !cfg!(debug_assertions),
            },
        });
        std::fs::write(path_out, serde_json::to_string_pretty(&value)? + "\n")
            .with_context(|| format!("writing {}", path_out.display()))?;
    }
    if !local_equals_full {
        bail!("local field updates disagree with a full rebuild");
    }
    if !goal_switch_equals_cold {
        bail!("a goal switch on the warm window cache disagrees with a cold rebuild");
    }
    Ok(())
}
