//! `cgfm record`: the recorder stage (cgfm-record) on the chosen channels of a domain,
//! writing MCAP until stopped (SIGINT/SIGTERM, the launcher's shutdown) or `--for`
//! seconds. Also usable as a `[[stage]]` of a graph file: the launcher's `CGFM_DOMAIN`
//! and `CGFM_STAGE` then name the domain and the stage (docs/recording.md).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use cgfm_record::raw::{RECORDABLE, parse_channel_list};
use cgfm_record::{RecorderConfig, RecorderStage};
use cgfm_stage::StageOptions;

#[derive(clap::Args)]
pub struct Args {
    /// The domain to record [default: $CGFM_DOMAIN, else cgfm].
    #[arg(long)]
    domain: Option<String>,
    /// Channels to record, comma-separated (e.g. sensor/rgbd,task/goal).
    #[arg(long, conflicts_with = "all")]
    channels: Option<String>,
    /// Record every channel (the default when --channels is not given).
    #[arg(long)]
    all: bool,
    /// The MCAP file to write.
    #[arg(long)]
    out: PathBuf,
    /// Stop after this many seconds.
    #[arg(long = "for")]
    for_s: Option<f64>,
    /// Leave the colour and depth images out of the viewer channels (the raw
    /// `sensor/rgbd` channel, when recorded, still has them).
    #[arg(long)]
    no_images: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let channels = match &args.channels {
        Some(list) => parse_channel_list(list).context("--channels")?,
        None => RECORDABLE.iter().map(|s| s.channel).collect(),
    };
    anyhow::ensure!(!channels.is_empty(), "--channels: no channel named");
    let duration = args
        .for_s
        .map(Duration::try_from_secs_f64)
        .transpose()
        .context("--for: expected a non-negative number of seconds")?;
    let mut options = StageOptions::from_env("recorder", 20.0)?;
    if let Some(domain) = args.domain {
        cgfm_bus::validate_name(&domain).context("--domain")?;
        options.domain = domain;
    }
    let mut stage = RecorderStage::new(RecorderConfig {
        path: args.out.clone(),
        channels: channels.clone(),
        images: !args.no_images,
        duration,
        queue_len: RecorderConfig::DEFAULT_QUEUE_LEN,
    })?;
    eprintln!(
        "record: {} channels of domain {} into {}",
        channels.len(),
        options.domain,
        args.out.display()
    );
    cgfm_stage::run(&mut stage, &options)
        .with_context(|| format!("recording into {}", args.out.display()))
}
