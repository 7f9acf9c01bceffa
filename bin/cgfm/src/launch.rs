//! `cgfm launch`: start every stage of a graph file as its own process and supervise it.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use cgfm_launch::{GraphConfig, LaunchOptions};

#[derive(clap::Args)]
pub struct Args {
    /// Graph file (TOML), e.g. config/example.toml.
    config: PathBuf,
    /// Stop everything cleanly after this many seconds.
    #[arg(long = "for", value_name = "SECONDS")]
    run_for_s: Option<f64>,
    /// Prefix of every iceoryx2 service and node name [default: the file's `domain`, else cgfm].
    #[arg(long)]
    domain: Option<String>,
    /// Stop the graph and exit non-zero as soon as a stage has failed (gave up after
    /// max_restarts); implied by --for.
    #[arg(long)]
    exit_on_failure: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let graph = GraphConfig::load(&args.config)?;
    let run_for = args
        .run_for_s
        .map(|seconds| {
            Duration::try_from_secs_f64(seconds)
                .ok()
                .filter(|d| !d.is_zero())
                .with_context(|| format!("--for {seconds}: expected a positive number of seconds"))
        })
        .transpose()?;
    let domain = args
        .domain
        .or_else(|| graph.domain.clone())
        .unwrap_or_else(|| cgfm_bus::DEFAULT_DOMAIN.to_owned());
    cgfm_bus::validate_name(&domain).context("--domain")?;
    cgfm_launch::launch(LaunchOptions {
        graph,
        domain: domain.clone(),
        exit_on_failure: args.exit_on_failure || run_for.is_some(),
        run_for,
    })
    .with_context(|| format!("launcher of domain `{domain}`"))
}
