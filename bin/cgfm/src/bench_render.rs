//! `cgfm bench render`: renderer frames per second on a 150-object procedural house,
//! against a brute-force baseline on the same poses, one thread; then mesh rows: the same
//! house tessellated to 10k, 100k and 1M triangles through parry3d's BVH, next to parry's
//! plain ray-by-ray cast (docs/bench.md). The measurement lives in `cgfm_sim::bench`;
//! this prints and writes it.

use std::path::PathBuf;

use cgfm_sim::bench::{
    MeshBenchConfig, RenderBenchConfig, TARGET_FPS, run_mesh_render_bench, run_render_bench,
};

use crate::scene::write_text;

#[derive(clap::Args)]
pub struct Args {
    /// Write the results as JSON here (keys fps, width, height, objects, ms_per_frame, baseline_*).
    #[arg(long)]
    json: Option<PathBuf>,
    #[arg(long, default_value_t = 300)]
    frames: usize,
    /// Frames for the (slow) brute-force baseline.
    #[arg(long, default_value_t = 20)]
    baseline_frames: usize,
    #[arg(long, default_value_t = 320)]
    width: u32,
    #[arg(long, default_value_t = 240)]
    height: u32,
    #[arg(long, default_value_t = 150)]
    objects: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Triangle counts of the mesh rows, comma-separated ("" for none).
    #[arg(long, default_value = "10000,100000,1000000")]
    mesh_triangles: String,
    /// Frames per mesh row.
    #[arg(long, default_value_t = 60)]
    mesh_frames: usize,
    /// Frames of parry's plain per-pixel cast per mesh row.
    #[arg(long, default_value_t = 5)]
    mesh_baseline_frames: usize,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let config = RenderBenchConfig {
        frames: args.frames,
        baseline_frames: args.baseline_frames,
        width: args.width,
        height: args.height,
        objects: args.objects,
        seed: args.seed,
    };
    let r = run_render_bench(&config)?;
    println!(
        "render bench: {} objects ({} boxes), {}x{}, 1 thread",
        r.objects, r.boxes, r.width, r.height
    );
    println!(
        "  columns      {:8.2} ms/frame  {:8.1} fps  ({} frames)",
        r.ms_per_frame, r.fps, r.frames
    );
    println!(
        "  grid DDA     {:8.2} ms/frame  {:8.1} fps  ({} frames)",
        r.grid_ms_per_frame, r.grid_fps, r.frames
    );
    println!(
        "  brute force  {:8.2} ms/frame  {:8.1} fps  ({} frames)",
        r.baseline_ms_per_frame, r.baseline_fps, r.baseline_frames
    );
    println!(
        "  speed-up {:.1}x; depth mismatches between the two: {} px",
        r.speedup, r.depth_mismatched_px
    );
    println!(
        "  target {TARGET_FPS} fps: {}",
        if r.meets_target { "met" } else { "NOT met" }
    );
    let triangles: Vec<usize> = args
        .mesh_triangles
        .split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<usize>()
                .map_err(|_| anyhow::anyhow!("--mesh-triangles: '{t}' is not a count"))
        })
        .collect::<anyhow::Result<_>>()?;
    let mesh_rows = if triangles.is_empty() {
        Vec::new()
    } else {
        run_mesh_render_bench(&MeshBenchConfig {
            triangles,
            frames: args.mesh_frames,
            baseline_frames: args.mesh_baseline_frames,
            width: args.width,
            height: args.height,
            objects: args.objects,
            seed: args.seed,
        })?
    };
    if !mesh_rows.is_empty() {
        println!("mesh rows: walls and objects tessellated, every pixel through parry3d's BVH");
        println!("  triangles   build s   ms/frame      fps   parry plain fps   target");
    }
    for m in &mesh_rows {
        println!(
            "  {:>9}  {:8.2}  {:9.2}  {:7.1}  {:16.1}   {} fps {}",
            m.triangles,
            m.build_s,
            m.ms_per_frame,
            m.fps,
            m.parry_plain_fps,
            m.target_fps,
            if m.meets_target { "met" } else { "NOT met" }
        );
    }
    if let Some(path) = args.json {
        let mut value = serde_json::to_value(&r)?;
        if let Some(map) = value.as_object_mut() {
            map.insert("mesh".into(), serde_json::to_value(&mesh_rows)?);
        }
        write_text(&path, &serde_json::to_string_pretty(&value)?)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
