//! `cgfm-field`: the semantic-frontier field of the current goal; `field/frontiers` out.

use cgfm_agent::runner::RunConfig;
use cgfm_graph_stages::text_embedder;
use cgfm_stages::FieldStage;

fn main() -> std::process::ExitCode {
    cgfm_stage::run_main("field", 20.0, |_| {
        let config = RunConfig::default();
        Ok(FieldStage::new(config.agent.field, text_embedder("field")?))
    })
}
