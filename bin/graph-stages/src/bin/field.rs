//! `cgfm-field`: the semantic-frontier field of the current goal; `field/frontiers` out.
//! It loads no text model: the goal's query comes from reasoning (`task/goal_query`).

use cgfm_agent::AgentConfig;
use cgfm_stages::FieldStage;

fn main() -> std::process::ExitCode {
    cgfm_stage::run_main("field", 20.0, |_| {
        Ok(FieldStage::new(AgentConfig::default()))
    })
}
