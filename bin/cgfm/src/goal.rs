//! `cgfm goal`: send an operator goal to a running robot graph (its `goals` stage), or
//! cancel one; with `--wait`, follow it to its end on `task/status`.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use cgfm_bus::Bus;
use cgfm_core::detection::ImageCrop;
use cgfm_wire::task::{
    COMMAND_SERVICE, GoalCommand, GoalReply, GoalSpec, GoalState, GoalStatus,
    MAX_GOAL_IMAGE_SIDE_PX,
};

/// Largest PNG file read for an image goal.
const MAX_IMAGE_FILE_BYTES: u64 = 32 << 20;
/// How long the goal stage has to answer a command.
const REPLY_TIMEOUT: Duration = Duration::from_secs(5);
/// How often `--wait` looks for status messages.
const POLL: Duration = Duration::from_millis(50);

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("goal").args(["text", "category", "image", "cancel"]).required(true)))]
pub struct Args {
    /// Domain of the running graph.
    #[arg(long, default_value = cgfm_bus::DEFAULT_DOMAIN)]
    domain: String,
    /// A natural-language description, e.g. "the red mug on the kitchen counter".
    text: Option<String>,
    /// An object category, e.g. `sofa`.
    #[arg(long)]
    category: Option<String>,
    /// A reference picture of the object (PNG).
    #[arg(long)]
    image: Option<PathBuf>,
    /// Cancel goal ID (active or queued), or the active goal without an ID.
    #[arg(long, value_name = "ID", num_args = 0..=1, default_missing_value = "active")]
    cancel: Option<String>,
    /// Wait for the goal's end: print it, exit 0 only when it succeeded.
    #[arg(long)]
    wait: bool,
    /// Give up waiting after this many seconds.
    #[arg(long, default_value_t = 900.0, value_name = "S")]
    wait_timeout_s: f64,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let command = command_of(&args)?;
    if !(args.wait_timeout_s.is_finite() && args.wait_timeout_s > 0.0) {
        bail!(
            "--wait-timeout-s {}: must be a positive number of seconds",
            args.wait_timeout_s
        );
    }
    let bus = Bus::open(&args.domain, &format!("goal-cli-{}", std::process::id()))
        .with_context(|| format!("joining domain `{}`", args.domain))?;
    // Subscribed before the command goes out, so no transition of the goal is missed.
    let statuses = bus.subscriber::<GoalStatus>()?;
    let client = bus.request_client(COMMAND_SERVICE)?;
    let request = cgfm_wire::encode(&command)?;
    let Some(bytes) = client.request(&request, REPLY_TIMEOUT)? else {
        bail!(
            "no goal stage answered on domain `{}` ({COMMAND_SERVICE}) within {} s: is a robot \
             graph with a `goals` stage running there (`cgfm launch config/robot-sim.toml`)?",
            args.domain,
            REPLY_TIMEOUT.as_secs()
        );
    };
    let reply = cgfm_wire::decode::<GoalReply>(&bytes).context("the goal stage's reply")?;
    let goal_id = match reply {
        GoalReply::Accepted { goal_id, ahead } => {
            println!("goal {goal_id} accepted ({ahead} ahead of it)");
            goal_id
        }
        GoalReply::Cancelled { goal_ids } => {
            let ids: Vec<String> = goal_ids.iter().map(u64::to_string).collect();
            println!("cancelled goal {}", ids.join(", "));
            return Ok(());
        }
        GoalReply::Rejected { reason } => bail!("the goal stage rejected the command: {reason}"),
    };
    if !args.wait {
        return Ok(());
    }
    let deadline = Instant::now() + Duration::from_secs_f64(args.wait_timeout_s);
    loop {
        let mut end = None;
        statuses.receive_all(|status| match status {
            Ok(status) if status.goal_id == goal_id => {
                println!("goal {goal_id} {:?}: {}", status.state, status.detail);
                if status.state.is_terminal() {
                    end = Some(status);
                }
            }
            Ok(_) => {}
            Err(error) => tracing::warn!("undecodable goal status: {error}"),
        })?;
        if let Some(status) = end {
            return match status.state {
                GoalState::Succeeded => Ok(()),
                state => bail!("goal {goal_id} ended {state:?}: {}", status.detail),
            };
        }
        if Instant::now() >= deadline {
            bail!(
                "goal {goal_id} did not end within {} s (it is still pursued; `cgfm goal \
                 --cancel {goal_id}` cancels it)",
                args.wait_timeout_s
            );
        }
        std::thread::sleep(POLL);
    }
}

fn command_of(args: &Args) -> anyhow::Result<GoalCommand> {
    let spec = match (&args.text, &args.category, &args.image, &args.cancel) {
        (_, _, _, Some(id)) if id == "active" => return Ok(GoalCommand::Cancel(None)),
        (_, _, _, Some(id)) => {
            let id = id
                .parse::<u64>()
                .with_context(|| format!("--cancel {id}: not a goal id"))?;
            return Ok(GoalCommand::Cancel(Some(id)));
        }
        (Some(text), None, None, None) => GoalSpec::Language(text.clone()),
        (None, Some(category), None, None) => GoalSpec::Category(category.clone()),
        (None, None, Some(path), None) => GoalSpec::Image(read_image(path)?),
        _ => bail!("give exactly one of: a description, --category, --image, --cancel"),
    };
    spec.validate().context("refusing the goal")?;
    Ok(GoalCommand::Submit(spec))
}

/// An image goal's picture: a PNG, at most [`MAX_GOAL_IMAGE_SIDE_PX`] a side, as RGB.
fn read_image(path: &Path) -> anyhow::Result<ImageCrop> {
    let shown = path.display();
    let size = std::fs::metadata(path)
        .with_context(|| format!("{shown}: cannot read the goal image"))?
        .len();
    if size > MAX_IMAGE_FILE_BYTES {
        bail!("{shown}: {size} bytes, more than the {MAX_IMAGE_FILE_BYTES} a goal image may have");
    }
    let file = std::fs::File::open(path)
        .with_context(|| format!("{shown}: cannot read the goal image"))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder
        .read_info()
        .with_context(|| format!("{shown}: not a readable PNG"))?;
    let (width, height) = (reader.info().width, reader.info().height);
    if width > MAX_GOAL_IMAGE_SIDE_PX || height > MAX_GOAL_IMAGE_SIDE_PX {
        bail!(
            "{shown}: {width}x{height} px; a goal image may be at most {MAX_GOAL_IMAGE_SIDE_PX} px a side"
        );
    }
    let mut buffer = vec![0; reader.output_buffer_size().unwrap_or(0)];
    let frame = reader
        .next_frame(&mut buffer)
        .with_context(|| format!("{shown}: not a readable PNG"))?;
    let pixels = &buffer[..frame.buffer_size()];
    let rgb = match frame.color_type {
        png::ColorType::Rgb => pixels.to_vec(),
        png::ColorType::Rgba => pixels
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        png::ColorType::Grayscale => pixels.iter().flat_map(|&g| [g, g, g]).collect(),
        png::ColorType::GrayscaleAlpha => pixels
            .chunks_exact(2)
            .flat_map(|p| [p[0], p[0], p[0]])
            .collect(),
        png::ColorType::Indexed => bail!("{shown}: indexed colours were not expanded"),
    };
    Ok(ImageCrop { width, height, rgb })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_png(path: &Path, width: u32, height: u32) {
        let file = std::fs::File::create(path).unwrap();
        let mut encoder = png::Encoder::new(file, width, height);
        encoder.set_color(png::ColorType::Rgba);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().unwrap();
        writer
            .write_image_data(&vec![7; (4 * width * height) as usize])
            .unwrap();
    }

    #[test]
    fn image_goals_are_read_as_rgb_and_bad_ones_refused_with_the_file_name() {
        let dir = std::env::temp_dir().join(format!("cgfm-goal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("mug.png");
        write_png(&good, 3, 2);
        let crop = read_image(&good).unwrap();
        assert_eq!((crop.width, crop.height, crop.rgb.len()), (3, 2, 18));

        let huge = dir.join("huge.png");
        write_png(&huge, MAX_GOAL_IMAGE_SIDE_PX + 1, 1);
        let error = format!("{:#}", read_image(&huge).unwrap_err());
        assert!(
            error.contains("huge.png") && error.contains("at most"),
            "{error}"
        );

        let garbage = dir.join("garbage.png");
        std::fs::write(&garbage, b"not a png").unwrap();
        let error = format!("{:#}", read_image(&garbage).unwrap_err());
        assert!(
            error.contains("garbage.png") && error.contains("PNG"),
            "{error}"
        );

        let missing = format!("{:#}", read_image(&dir.join("missing.png")).unwrap_err());
        assert!(missing.contains("missing.png"), "{missing}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
