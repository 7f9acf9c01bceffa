//! The episode arguments every command that runs episodes takes (`demo`, `drill`, `soak`,
//! `eval`, `episodes generate`): one definition and one validation. The defaults are
//! evaluation's (5–8 subtasks, GOAT-Bench's 500 steps); a command with others says so
//! on its own struct, e.g.
//! `#[command(mut_arg("max_steps", |a| a.default_value("300")))]`, which `--help` shows.

/// Subtasks per episode and the step budget per subtask (flatten it into a command).
#[derive(clap::Args, Clone, Copy, Debug, PartialEq, Eq)]
pub struct EpisodeShape {
    /// Fewest subtasks per episode.
    #[arg(long, default_value_t = 5)]
    pub min_subtasks: usize,
    /// Most subtasks per episode.
    #[arg(long, default_value_t = 8)]
    pub max_subtasks: usize,
    /// Step budget per subtask (GOAT-Bench: 500).
    #[arg(long, default_value_t = 500)]
    pub max_steps: u32,
}

impl EpisodeShape {
    /// Refuses shapes no episode can have, naming the flag.
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.min_subtasks >= 1 && self.min_subtasks <= self.max_subtasks,
            "--min-subtasks {} and --max-subtasks {}: need 1 <= min <= max",
            self.min_subtasks,
            self.max_subtasks
        );
        anyhow::ensure!(self.max_steps > 0, "--max-steps must be at least 1");
        Ok(())
    }

    pub fn subtasks(&self) -> (usize, usize) {
        (self.min_subtasks, self.max_subtasks)
    }

    /// The episode of `seed` in this shape, as the simulator stage is told it.
    pub fn with_seed(&self, seed: u64) -> EpisodeEnv {
        EpisodeEnv {
            seed,
            min_subtasks: self.min_subtasks,
            max_subtasks: self.max_subtasks,
            max_steps: self.max_steps,
        }
    }
}

/// The episode the simulator stage of a launched graph runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EpisodeEnv {
    pub seed: u64,
    pub min_subtasks: usize,
    pub max_subtasks: usize,
    pub max_steps: u32,
}

impl EpisodeEnv {
    /// The environment variables the simulator stage reads it from.
    pub fn vars(&self) -> [(&'static str, String); 4] {
        [
            ("CGFM_DEMO_SEED", self.seed.to_string()),
            ("CGFM_DEMO_MIN_SUBTASKS", self.min_subtasks.to_string()),
            ("CGFM_DEMO_MAX_SUBTASKS", self.max_subtasks.to_string()),
            ("CGFM_DEMO_MAX_STEPS", self.max_steps.to_string()),
        ]
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    #[command(mut_arg("min_subtasks", |a| a.default_value("3")))]
    #[command(mut_arg("max_subtasks", |a| a.default_value("3")))]
    #[command(mut_arg("max_steps", |a| a.default_value("300")))]
    struct Demo {
        #[command(flatten)]
        episode: EpisodeShape,
    }

    #[derive(Parser)]
    struct Eval {
        #[command(flatten)]
        episode: EpisodeShape,
    }

    #[test]
    fn each_command_keeps_its_defaults_and_bad_shapes_are_refused() {
        let demo = Demo::try_parse_from(["demo"]).expect("parse").episode;
        assert_eq!((demo.subtasks(), demo.max_steps), ((3, 3), 300));
        let eval = Eval::try_parse_from(["eval", "--max-steps", "200"]).expect("parse");
        assert_eq!(
            (eval.episode.subtasks(), eval.episode.max_steps),
            ((5, 8), 200)
        );
        assert!(eval.episode.validate().is_ok());
        let bad = Eval::try_parse_from(["eval", "--min-subtasks", "9"]).expect("parse");
        let err = bad.episode.validate().expect_err("min > max").to_string();
        assert!(err.contains("--min-subtasks 9"), "{err}");
        let zero = Demo::try_parse_from(["demo", "--max-steps", "0"]).expect("parse");
        assert!(zero.episode.validate().is_err());
        let env = demo.with_seed(4);
        assert_eq!(env.vars()[0], ("CGFM_DEMO_SEED", "4".to_owned()));
        assert_eq!(env.vars()[3], ("CGFM_DEMO_MAX_STEPS", "300".to_owned()));
    }
}
