//! `cgfm bench perception`: median ms per frame and frames/s of each configured ONNX model
//! and of the whole chain, with the Rust preprocessing of the same frame as the in-run
//! baseline (docs/bench.md). The measurement lives in `cgfm_perception::bench`.

use std::path::PathBuf;

use anyhow::Context;
use cgfm_perception::PerceptionConfig;
use cgfm_perception::bench::run_perception_bench;

use crate::scene::write_text;

#[derive(clap::Args)]
pub struct Args {
    /// Model config (see docs/perception.md); the tiny test models by default.
    #[arg(long, default_value = "config/perception-tiny.toml")]
    models: PathBuf,
    #[arg(long, default_value_t = 640)]
    width: u32,
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// Untimed runs before measuring.
    #[arg(long, default_value_t = 3)]
    warmup: usize,
    /// Timed runs per step (the median is reported).
    #[arg(long, default_value_t = 20)]
    runs: usize,
    /// Write the rows as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let config = PerceptionConfig::load(&args.models)?;
    let bench = run_perception_bench(&config, args.width, args.height, args.warmup, args.runs)
        .with_context(|| format!("benchmarking the models of {}", args.models.display()))?;
    println!(
        "perception bench: {} on a {}x{} synthetic RGB-D frame, provider {}, median of {} runs",
        args.models.display(),
        bench.width,
        bench.height,
        bench.provider,
        args.runs
    );
    println!();
    println!("| step | kind | median ms | frames/s | items |");
    println!("|---|---|---:|---:|---:|");
    for r in &bench.rows {
        println!(
            "| {} | {} | {:.2} | {:.1} | {} |",
            r.name, r.kind, r.median_ms, r.frames_per_s, r.items
        );
    }
    if let Some(path) = &args.json {
        let json = serde_json::to_string_pretty(&bench)?;
        write_text(path, &json)?;
    }
    Ok(())
}
