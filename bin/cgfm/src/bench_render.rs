//! `cgfm bench render`: renderer frames per second on a 150-object procedural house,
//! against a brute-force baseline on the same poses, one thread (docs/bench.md). The
//! measurement lives in `cgfm_sim::bench`; this prints and writes it.

use std::path::PathBuf;

use cgfm_sim::bench::{RenderBenchConfig, TARGET_FPS, run_render_bench};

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
    if let Some(path) = args.json {
        write_text(&path, &serde_json::to_string_pretty(&r)?)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
