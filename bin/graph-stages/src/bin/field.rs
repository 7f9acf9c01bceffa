//! `cgfm-field`: the semantic-frontier field of the current goal; `field/frontiers` out.

use cgfm_agent::AgentConfig;
use cgfm_graph_stages::text_embedder;
use cgfm_stages::FieldStage;

fn main() -> std::process::ExitCode {
    cgfm_stage::run_main("field", 20.0, |_| {
        Ok(FieldStage::new(
            AgentConfig::default(),
            text_embedder("field")?,
        ))
    })
}
