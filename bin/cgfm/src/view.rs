//! `cgfm view`: the live viewer stage (cgfm-view) on a domain — a Foxglove WebSocket
//! server with the viewer channels of a recording (map, field, scene graph, destination,
//! robot and camera transforms, camera images, log), until stopped (SIGINT/SIGTERM, the
//! launcher's shutdown) or `--for` seconds. Also usable as a `[[stage]]` of a graph file
//! (docs/recording.md).

use std::time::Duration;

use anyhow::Context;
use cgfm_stage::StageOptions;
use cgfm_view::{ViewConfig, ViewStage};

#[derive(clap::Args)]
pub struct Args {
    /// The domain to show [default: $CGFM_DOMAIN, else cgfm].
    #[arg(long)]
    domain: Option<String>,
    /// The address to listen on. The server has no authentication: anything but
    /// loopback shows the run to the whole network.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// The TCP port (0: a free one, printed at start).
    #[arg(long, default_value_t = ViewConfig::DEFAULT_PORT)]
    port: u16,
    /// Do not offer the colour and depth images.
    #[arg(long)]
    no_images: bool,
    /// Stop after this many seconds.
    #[arg(long = "for")]
    for_s: Option<f64>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let duration = args
        .for_s
        .map(Duration::try_from_secs_f64)
        .transpose()
        .context("--for: expected a non-negative number of seconds")?;
    let mut options = StageOptions::from_env("view", 20.0)?;
    if let Some(domain) = args.domain {
        cgfm_bus::validate_name(&domain).context("--domain")?;
        options.domain = domain;
    }
    let mut stage = ViewStage::new(&ViewConfig {
        host: args.host.clone(),
        port: args.port,
        images: !args.no_images,
        duration,
    })?;
    // The test and `cgfm demo --view` read this line for the port.
    eprintln!(
        "view: domain {} on ws://{}:{} (Foxglove: Open connection → Foxglove WebSocket; layout config/foxglove-layout.json)",
        options.domain,
        args.host,
        stage.port()
    );
    cgfm_stage::run(&mut stage, &options).context("running the viewer")
}
