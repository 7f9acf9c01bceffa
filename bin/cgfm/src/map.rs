//! `cgfm map inspect MAP.yaml [--robot X,Y] [--goal X,Y] [--png FILE] [--json FILE]`
//! (docs/core.md, map_server): reads a ROS map_server map (YAML + PGM, or a PNG image), and
//! reports its size, free / obstacle / unknown area, the frontiers, the area reachable from
//! the robot and, with `--goal`, the A* path. The parsing is cgfm-core's `map_server`; this
//! module only reads and writes files.

use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use cgfm_core::frontier::{Frontier, FrontierConfig, extract_frontiers};
use cgfm_core::geodesic::{DistanceField, geodesic_from, geodesic_from_sources};
use cgfm_core::grid::{CellIndex, CellState, OccupancyGrid, TraversableMask, UnknownCells};
use cgfm_core::map_server::{GreyImage, grid_from_map, parse_map_yaml, parse_pgm};
use cgfm_core::planner::{GridPath, PlanError, astar};
use serde_json::json;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: MapCommand,
}

#[derive(clap::Subcommand)]
enum MapCommand {
    /// Areas, frontiers, reachability and an optional A* path of a map_server map.
    Inspect(InspectArgs),
}

#[derive(clap::Args)]
struct InspectArgs {
    /// The map's YAML file (its `image` is read relative to it).
    map: PathBuf,
    /// Robot position `X,Y` in metres (map frame).
    #[arg(long, value_parser = parse_xy)]
    robot: Option<(f64, f64)>,
    /// Goal position `X,Y` in metres; plans an A* path from the robot.
    #[arg(long, value_parser = parse_xy)]
    goal: Option<(f64, f64)>,
    /// Draw map, frontiers and path into this PNG.
    #[arg(long)]
    png: Option<PathBuf>,
    /// Write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Robot radius used to inflate obstacles.
    #[arg(long, default_value_t = 0.18)]
    robot_radius_m: f64,
    /// Frontier clusters shorter than this are dropped.
    #[arg(long, default_value_t = 0.5)]
    min_frontier_m: f64,
}

fn parse_xy(s: &str) -> Result<(f64, f64), String> {
    let (x, y) = s
        .split_once(',')
        .ok_or_else(|| format!("expected X,Y, got `{s}`"))?;
    let num = |v: &str| {
        v.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("`{v}` is not a finite number"))
    };
    Ok((num(x)?, num(y)?))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        MapCommand::Inspect(a) => inspect(a),
    }
}

/// Load a map_server map: YAML, then its PGM or PNG image.
pub fn load_map(yaml_path: &Path) -> anyhow::Result<OccupancyGrid> {
    let text = std::fs::read_to_string(yaml_path)
        .with_context(|| format!("reading {}", yaml_path.display()))?;
    let meta = parse_map_yaml(&text).with_context(|| format!("parsing {}", yaml_path.display()))?;
    let image_path = {
        let p = Path::new(&meta.image);
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            yaml_path.parent().unwrap_or(Path::new(".")).join(p)
        }
    };
    let is_png = image_path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    let image = if is_png {
        read_png_grey(&image_path)?
    } else {
        let bytes = std::fs::read(&image_path)
            .with_context(|| format!("reading {}", image_path.display()))?;
        parse_pgm(&bytes).with_context(|| format!("parsing {}", image_path.display()))?
    };
    grid_from_map(&meta, &image)
        .with_context(|| format!("building the grid of {}", yaml_path.display()))
}

/// A PNG as 8-bit grey (mean of the colour channels, alpha ignored), as map_server reads it.
fn read_png_grey(path: &Path) -> anyhow::Result<GreyImage> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut decoder = png::Decoder::new(BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder
        .read_info()
        .with_context(|| format!("decoding {}", path.display()))?;
    let size = reader.output_buffer_size().context("PNG image too large")?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .with_context(|| format!("decoding {}", path.display()))?;
    let channels = info.color_type.samples();
    let colour = match info.color_type {
        png::ColorType::GrayscaleAlpha | png::ColorType::Grayscale => 1,
        _ => 3,
    };
    let mut pixels = Vec::with_capacity((info.width * info.height) as usize);
    for row in buf.chunks(info.line_size).take(info.height as usize) {
        for px in row.chunks(channels).take(info.width as usize) {
            let sum: u32 = px[..colour].iter().map(|&v| u32::from(v)).sum();
            pixels.push((sum / colour as u32) as u8);
        }
    }
    Ok(GreyImage {
        width: info.width,
        height: info.height,
        pixels,
    })
}

struct PathReport {
    found: bool,
    length_m: Option<f64>,
    plan_ms: f64,
    error: Option<String>,
    path: Option<GridPath>,
}

fn inspect(args: InspectArgs) -> anyhow::Result<()> {
    let grid = load_map(&args.map)?;
    let res = grid.resolution_m();
    let area = grid.cell_area_m2();
    let (unknown, free, obstacle) = grid.state_counts();
    let mask = grid.traversable(args.robot_radius_m, UnknownCells::Blocked);
    let robot_cell = match args.robot {
        Some((x, y)) => Some(
            grid.world_to_cell(x, y)
                .with_context(|| format!("robot ({x}, {y}) is outside the map"))?,
        ),
        None => None,
    };
    if let Some(c) = robot_cell.filter(|&c| !mask.is_passable(c)) {
        let state = grid.get(c).map_or("outside", |s| match s {
            CellState::Obstacle => "an obstacle",
            CellState::Unknown => "unknown space",
            CellState::Free => "the inflated margin of an obstacle",
        });
        eprintln!(
            "warning: the robot's cell ({}, {}) is {state}; it can only step out of it",
            c.col, c.row
        );
    }
    if args.goal.is_some() && robot_cell.is_none() {
        bail!("--goal needs --robot (the path starts at the robot)");
    }
    // Reachability: from the robot, or (without one) from every traversable cell.
    let distance: DistanceField = match robot_cell {
        Some(c) => geodesic_from(&mask, c),
        None => {
            let all: Vec<CellIndex> = (0..grid.len())
                .map(|i| grid.cell_at(i))
                .filter(|&c| mask.is_passable(c))
                .collect();
            geodesic_from_sources(&mask, &all, f64::INFINITY)
        }
    };
    let frontier_config = FrontierConfig {
        min_cluster_size_m: args.min_frontier_m,
        ..FrontierConfig::default()
    };
    let frontiers = extract_frontiers(&grid, &mask, &distance, &frontier_config);
    let reachable_m2 = robot_cell.map(|_| distance.reachable_count() as f64 * area);
    let path = match (robot_cell, args.goal) {
        (Some(start), Some((gx, gy))) => Some(plan(&grid, &mask, start, gx, gy)),
        _ => None,
    };

    println!("map {}", args.map.display());
    println!(
        "size        {} x {} cells at {res} m = {:.2} m x {:.2} m, origin ({}, {})",
        grid.width(),
        grid.height(),
        f64::from(grid.width()) * res,
        f64::from(grid.height()) * res,
        grid.origin_x_m(),
        grid.origin_y_m()
    );
    println!("free        {:.2} m²", free as f64 * area);
    println!("obstacle    {:.2} m²", obstacle as f64 * area);
    println!("unknown     {:.2} m²", unknown as f64 * area);
    match reachable_m2 {
        Some(r) => println!(
            "reachable   {r:.2} m² from the robot (radius {} m)",
            args.robot_radius_m
        ),
        None => println!("reachable   (no --robot)"),
    }
    println!("frontiers   {}", frontiers.len());
    for f in &frontiers {
        let travel = if robot_cell.is_some() {
            format!(", {:.2} m away", f.travel_distance_m)
        } else {
            String::new()
        };
        println!(
            "  waypoint ({:.2}, {:.2}) size {:.2} m{travel}",
            f.waypoint_m.0, f.waypoint_m.1, f.size_m
        );
    }
    if let Some(p) = &path {
        match (&p.length_m, &p.error) {
            (Some(l), _) => println!("path        {l:.2} m, planned in {:.3} ms", p.plan_ms),
            (None, Some(e)) => println!("path        not found: {e} ({:.3} ms)", p.plan_ms),
            (None, None) => println!("path        not found"),
        }
    }

    if let Some(out) = &args.json {
        let mut value = json!({
            "width": grid.width(),
            "height": grid.height(),
            "resolution": res,
            "free_m2": free as f64 * area,
            "obstacle_m2": obstacle as f64 * area,
            "unknown_m2": unknown as f64 * area,
            "reachable_m2": reachable_m2,
            "frontiers": frontiers.iter().map(|f| json!({
                "x": f.waypoint_m.0,
                "y": f.waypoint_m.1,
                "size": f.size_m,
            })).collect::<Vec<_>>(),
        });
        if let Some(p) = &path {
            value["path"] = json!({
                "length_m": p.length_m,
                "plan_ms": p.plan_ms,
                "found": p.found,
                "error": p.error,
            });
        }
        std::fs::write(out, serde_json::to_string_pretty(&value)? + "\n")
            .with_context(|| format!("writing {}", out.display()))?;
    }
    if let Some(out) = &args.png {
        draw_png(
            out,
            &grid,
            &mask,
            &frontiers,
            path.as_ref().and_then(|p| p.path.as_ref()),
            robot_cell,
        )?;
    }
    Ok(())
}

fn plan(
    grid: &OccupancyGrid,
    mask: &TraversableMask,
    start: CellIndex,
    gx: f64,
    gy: f64,
) -> PathReport {
    let t = Instant::now();
    let result = match grid.world_to_cell(gx, gy) {
        None => Err(PlanError::GoalOutside(gx, gy)),
        Some(goal) => astar(mask, start, goal),
    };
    let plan_ms = t.elapsed().as_secs_f64() * 1e3;
    match result {
        Ok(p) => PathReport {
            found: true,
            length_m: Some(p.length_m),
            plan_ms,
            error: None,
            path: Some(p),
        },
        Err(e) => PathReport {
            found: false,
            length_m: None,
            plan_ms,
            error: Some(e.to_string()),
            path: None,
        },
    }
}

/// Map in grey levels (free white, inflated margin light grey, unknown mid grey,
/// obstacle black), frontier cells red, waypoints blue, path green, robot orange.
fn draw_png(
    out: &Path,
    grid: &OccupancyGrid,
    mask: &TraversableMask,
    frontiers: &[Frontier],
    path: Option<&GridPath>,
    robot: Option<CellIndex>,
) -> anyhow::Result<()> {
    let (w, h) = (grid.width() as usize, grid.height() as usize);
    let mut rgb = vec![0u8; w * h * 3];
    let mut put = |c: CellIndex, colour: [u8; 3]| {
        if grid.contains(c) {
            // Image row 0 is the map's top (highest y).
            let i = ((h - 1 - c.row as usize) * w + c.col as usize) * 3;
            rgb[i..i + 3].copy_from_slice(&colour);
        }
    };
    for i in 0..grid.len() {
        let c = grid.cell_at(i);
        let colour = match grid.state_at_index(i) {
            CellState::Obstacle => [0, 0, 0],
            CellState::Unknown => [128, 128, 128],
            CellState::Free if mask.is_passable(c) => [255, 255, 255],
            CellState::Free => [210, 210, 210],
        };
        put(c, colour);
    }
    for f in frontiers {
        for &c in &f.cells {
            put(c, [220, 30, 30]);
        }
    }
    if let Some(p) = path {
        for &c in &p.cells {
            put(c, [20, 170, 40]);
        }
    }
    let mut disc = |centre: CellIndex, colour: [u8; 3]| {
        for dr in -2i64..=2 {
            for dc in -2i64..=2 {
                let (cc, rr) = (i64::from(centre.col) + dc, i64::from(centre.row) + dr);
                if cc >= 0 && rr >= 0 && dc * dc + dr * dr <= 4 {
                    put(CellIndex::new(cc as u32, rr as u32), colour);
                }
            }
        }
    };
    for f in frontiers {
        disc(f.waypoint, [30, 60, 230]);
    }
    if let Some(r) = robot {
        disc(r, [255, 140, 0]);
    }
    cgfm_picture::write_rgb_png(out, grid.width(), grid.height(), &rgb)?;
    Ok(())
}
