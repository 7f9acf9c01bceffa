//! The demo's episode for a seed, derived exactly as `cgfm eval --episodes 1 --seed S`
//! derives its single episode (one procedural house with seed S, episode seed
//! S · 1 000 003, detector seed S), so the graph and the in-process run can be compared.

use cgfm_eval::runner::RunConfig;
use cgfm_eval::seeding;
use cgfm_sim::episode::{Episode, generate_episodes};
use cgfm_sim::generate::generate_house;
use cgfm_sim::scene::Scene;

use crate::SimStageError;

/// A scene, one episode in it, and the run configuration for a seed.
#[derive(Clone, Debug)]
pub struct DemoEpisode {
    pub scene: Scene,
    pub episode: Episode,
    pub run: RunConfig,
}

/// The episode `cgfm eval --episodes 1 --seed seed --min-subtasks min --max-subtasks max
/// --max-steps max_steps` runs.
pub fn demo_episode(
    seed: u64,
    subtasks: (usize, usize),
    max_steps: u32,
) -> Result<DemoEpisode, SimStageError> {
    demo_episode_at(seed, 0, subtasks, max_steps)
}

/// Episode `index` of the run `cgfm eval --seed seed` makes (each in its own house): what
/// the simulator stage runs when it runs several episodes back to back.
pub fn demo_episode_at(
    seed: u64,
    index: usize,
    subtasks: (usize, usize),
    max_steps: u32,
) -> Result<DemoEpisode, SimStageError> {
    let scene = generate_house(&seeding::house(seed, index));
    let config = seeding::episodes(seed, index, subtasks, max_steps);
    let episode = generate_episodes(&scene, 1, &config)
        .map_err(|e| SimStageError::Episode(e.to_string()))?
        .into_iter()
        .next()
        .ok_or_else(|| SimStageError::Episode("no episode generated".to_owned()))?;
    let run = seeding::run_config(seed);
    Ok(DemoEpisode {
        scene,
        episode,
        run,
    })
}
