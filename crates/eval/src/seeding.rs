//! How one benchmark seed S becomes houses, episodes and detector noise. `cgfm eval` and
//! the process-graph demo both derive their runs here, so that the demo's episode for S is
//! exactly the one `cgfm eval --episodes 1 --seed S` runs.

use cgfm_sim::episode::EpisodeConfig;
use cgfm_sim::generate::{GeneratorConfig, HouseSize};

use crate::runner::RunConfig;

/// The procedural house `index` of a run with `seed` (the default, small size).
pub fn house(seed: u64, index: usize) -> GeneratorConfig {
    house_sized(seed, index, HouseSize::Small)
}

/// [`house`] of a given size: the same house seed, a different generator layout.
pub fn house_sized(seed: u64, index: usize, size: HouseSize) -> GeneratorConfig {
    GeneratorConfig {
        seed: seed.wrapping_add(index as u64),
        target_objects: None,
        size,
    }
}

/// The episode generator's settings for the scene `scene_index` of a run with `seed`.
pub fn episodes(
    seed: u64,
    scene_index: usize,
    subtasks: (usize, usize),
    max_steps_per_subtask: u32,
) -> EpisodeConfig {
    EpisodeConfig {
        seed: seed
            .wrapping_mul(1_000_003)
            .wrapping_add(scene_index as u64),
        subtasks,
        max_steps_per_subtask,
        ..EpisodeConfig::default()
    }
}

/// The run settings of a run with `seed` (the simulated detector's noise is seeded by it).
pub fn run_config(seed: u64) -> RunConfig {
    let mut run = RunConfig::default();
    run.sim.detector.seed = seed;
    run
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn house_is_the_small_size_of_house_sized() {
        assert_eq!(house(3, 2), house_sized(3, 2, HouseSize::Small));
        assert_eq!(house(3, 2).seed, 5);
        assert_eq!(house_sized(3, 2, HouseSize::Large).size, HouseSize::Large);
    }
}
