//! Reasoning with a vision-language model for CGFM-Nav (paper §II-C1, §II-C2, §II-C4).
//!
//! This crate is the I/O shell around the pure key-subgraph selection in
//! `cgfm_core::subgraph`: it renders the key subgraph, the decision memory and the goal
//! into user-editable prompts (`config/prompts/`), sends them with the observation
//! images (PNG data URLs) to an OpenAI-compatible `/v1/chat/completions` endpoint
//! (vLLM, Ollama, llama.cpp server, or a cloud API), parses the answers strictly, and
//! implements cgfm-agent's `Reasoner` as [`VlmReasoner`]. Whenever the endpoint is
//! down, too slow or answers garbage after its retries, the built-in rule reasoner
//! decides that cycle and the fallback is counted ([`VlmStats`]).
//!
//! It must not hold the navigation state (graph, field, memory, multiview bookkeeping
//! live in cgfm-agent), reimplement core algorithms, or download anything: the model is
//! whatever server the user points it at.

pub mod client;
pub mod config;
pub mod error;
pub mod image;
pub mod local_server;
pub mod parse;
pub mod prompt;
pub mod reasoner;
pub mod stats;

use std::path::PathBuf;

use cgfm_agent::reasoner::{Reasoner, RuleConfig, RuleReasoner};

pub use client::{ChatClient, Usage};
pub use config::VlmConfig;
pub use error::{CallError, ReasonError};
pub use parse::{DecisionAnswer, ParseError, parse_decision, parse_selection, parse_verification};
pub use prompt::{PromptKind, PromptSet};
pub use reasoner::VlmReasoner;
pub use stats::{StatsHandle, VlmStats, VlmSummary};

/// Which reasoner a command line asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReasonerKind {
    /// The built-in rule reasoner (offline default).
    Rule,
    /// A VLM behind an OpenAI-compatible endpoint, the rule reasoner as fallback.
    Vlm,
}

impl ReasonerKind {
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "rule" => Some(Self::Rule),
            "vlm" => Some(Self::Vlm),
            _ => None,
        }
    }
}

/// Command-line overrides of the VLM settings.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VlmOptions {
    /// A `vlm.toml`; without one the defaults apply (prompts from `config/prompts`).
    pub config_path: Option<PathBuf>,
    pub url: Option<String>,
    pub model: Option<String>,
}

impl VlmOptions {
    /// The config file (or defaults) with the overrides applied, validated.
    pub fn resolve(&self) -> Result<VlmConfig, ReasonError> {
        let mut config = match &self.config_path {
            Some(path) => VlmConfig::from_file(path)?,
            None => VlmConfig::default(),
        };
        if let Some(url) = &self.url {
            config.url = url.clone();
        }
        if let Some(model) = &self.model {
            config.model = model.clone();
        }
        config.validate().map_err(ReasonError::Invalid)?;
        Ok(config)
    }
}

/// A reasoner ready for `cgfm_agent::Agent::new`, and the VLM's counters if it is one.
pub struct BuiltReasoner {
    pub reasoner: Box<dyn Reasoner + Send>,
    pub vlm_stats: Option<StatsHandle>,
}

/// Builds the reasoner a command line asked for.
pub fn build_reasoner(
    kind: ReasonerKind,
    options: &VlmOptions,
    rule: RuleConfig,
) -> Result<BuiltReasoner, ReasonError> {
    match kind {
        ReasonerKind::Rule => Ok(BuiltReasoner {
            reasoner: Box::new(RuleReasoner::new(rule)),
            vlm_stats: None,
        }),
        ReasonerKind::Vlm => {
            let vlm = VlmReasoner::new(options.resolve()?, RuleReasoner::new(rule))?;
            let stats = vlm.stats();
            Ok(BuiltReasoner {
                reasoner: Box::new(vlm),
                vlm_stats: Some(stats),
            })
        }
    }
}
