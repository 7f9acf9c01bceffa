//! `cgfm-reasoning`: decisions and verification with the rule reasoner or a VLM;
//! `nav/destination` and `reason/verdict` out.

use std::path::PathBuf;
use std::sync::Arc;

use cgfm_agent::navigator::Navigator;
use cgfm_agent::{AgentConfig, Policy, RuleConfig};
use cgfm_embed::Embed;
use cgfm_graph_stages::{RunMode, failed, run_file, text_embedder};
use cgfm_reason::{ReasonerKind, VlmOptions, build_reasoner};
use cgfm_stage::{DEFAULT_PATIENCE, RemoteEmbedder};
use cgfm_stages::{MotionGate, ReasoningStage, ReasoningStageConfig, StagesError};
use clap::Parser;

#[derive(Parser)]
#[command(
    about = "Reasoning stage: graph deltas, grid, field, goal, odometry, route status in; orders and verdicts out"
)]
struct Args {
    #[arg(long, env = "CGFM_MODE", value_enum, default_value = "lockstep")]
    mode: RunMode,
    /// cgfm, nearest-frontier or graph-only.
    #[arg(long, env = "CGFM_POLICY", default_value = "cgfm")]
    policy: String,
    /// rule (built-in) or vlm (OpenAI-compatible endpoint with rule fallback).
    #[arg(long, env = "CGFM_REASONER", default_value = "rule")]
    reasoner: String,
    #[arg(long, env = "CGFM_VLM_CONFIG")]
    vlm_config: Option<PathBuf>,
    #[arg(long, env = "CGFM_VLM_URL")]
    vlm_url: Option<String>,
    #[arg(long, env = "CGFM_VLM_MODEL")]
    vlm_model: Option<String>,
    /// Write one picture per subtask here (default: $CGFM_RUN_DIR/pictures when set).
    #[arg(long)]
    pictures: Option<PathBuf>,
    /// Continuous motion (a controller follows nav/path; free-running only): decide a
    /// frame only once the robot moved about one discrete action since the last one
    /// (docs/robot.md, robot-like simulator mode).
    #[arg(long)]
    continuous: bool,
    /// Where text embeddings come from: `service` asks the graph's `embed/text` service
    /// (mapping holds the model; this process loads none), `local` loads MiniLM here.
    #[arg(
        long,
        env = "CGFM_REASONING_EMBEDDER",
        value_enum,
        default_value = "service"
    )]
    embedder: EmbedderSource,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum EmbedderSource {
    Service,
    Local,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    cgfm_stage::run_main("reasoning", 20.0, |stage| {
        let policy = Policy::from_name(&args.policy)
            .ok_or_else(|| failed("reasoning", format!("--policy {}: unknown", args.policy)))?;
        let kind = ReasonerKind::from_name(&args.reasoner).ok_or_else(|| {
            failed(
                "reasoning",
                format!("--reasoner {}: expected rule or vlm", args.reasoner),
            )
        })?;
        // The bus client is single-threaded, like this stage: the navigator it is shared
        // with (through the `Arc` every navigator takes) never leaves this thread.
        #[allow(clippy::arc_with_non_send_sync)]
        let embedder: Arc<dyn Embed> = match args.embedder {
            EmbedderSource::Local => text_embedder("reasoning")?,
            EmbedderSource::Service => Arc::new(RemoteEmbedder::connect(
                &stage.domain,
                &stage.name,
                DEFAULT_PATIENCE,
            )?),
        };
        let agent_config = AgentConfig::default();
        let options = VlmOptions {
            config_path: args.vlm_config.clone(),
            url: args.vlm_url.clone(),
            model: args.vlm_model.clone(),
        };
        let rule = RuleConfig::default();
        let navigator_config = agent_config.clone();
        let make_navigator = move || -> Result<Navigator, StagesError> {
            let built = build_reasoner(kind, &options, rule)
                .map_err(|e| StagesError::Episode(format!("reasoner: {e}")))?;
            Ok(Navigator::new(
                navigator_config.clone(),
                policy,
                embedder.clone(),
                built.reasoner,
            ))
        };
        ReasoningStage::new(
            agent_config,
            ReasoningStageConfig {
                lockstep: args.mode.is_lockstep(),
                pictures_dir: args.pictures.clone().or_else(|| run_file("pictures")),
                motion_gate: (args.continuous && !args.mode.is_lockstep())
                    .then(MotionGate::default),
            },
            Box::new(make_navigator),
        )
        .map_err(cgfm_stage::StageError::from)
    })
}
