//! `cgfm episodes`: generate GOAT-style lifelong episodes (docs/simulator.md).

use std::path::{Path, PathBuf};

use anyhow::Context;
use cgfm_sim::episode::{EpisodeSet, generate_episodes};
use cgfm_sim::generate::generate_house;
use cgfm_sim::metrics::summarise;
use cgfm_sim::oracle::run_oracle;
use cgfm_sim::render::CameraConfig;
use cgfm_sim::scene::Scene;
use cgfm_sim::{SimConfig, Simulator};

use crate::episode_args::EpisodeShape;
use crate::scene::{read_scene, write_text};

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: EpisodesCommand,
}

#[derive(clap::Args)]
#[command(mut_arg("max_subtasks", |a| a.default_value("10")))]
struct GenerateArgs {
    /// "procedural", or a directory of scene JSON files.
    #[arg(long)]
    scenes: String,
    /// Number of episodes in total (spread round-robin over the scenes).
    #[arg(long)]
    count: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long)]
    out: PathBuf,
    /// Procedural only: how many houses (default: min(count, 5)).
    #[arg(long)]
    houses: Option<usize>,
    /// Procedural only: where the houses' scene files go (default: <out dir>/scenes).
    #[arg(long)]
    scene_dir: Option<PathBuf>,
    #[command(flatten)]
    episode: EpisodeShape,
}

#[derive(clap::Subcommand)]
enum EpisodesCommand {
    /// Generate episodes on procedural houses or on every scene file of a directory.
    Generate(GenerateArgs),
    /// Validate an episode file against its scenes and run the ground-truth oracle
    /// (greedy on geodesic distance) through it: how solvable the episodes are.
    Check {
        episodes: PathBuf,
        /// Directory holding `<scene_id>.json` for every scene the episodes use.
        #[arg(long)]
        scenes: PathBuf,
        /// Write the oracle's SR/SPL summary as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Convert a GOAT-Bench episode file (`<split>/content/<scene>.json.gz` or plain
    /// JSON) into cgfm's episode format, onto scenes imported with `scene import-hm3d`.
    ImportGoat {
        file: PathBuf,
        /// Directory holding `<scene>.json` for every scene the file uses.
        #[arg(long)]
        scenes: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Step budget per subtask (GOAT-Bench: 500).
        #[arg(long, default_value_t = 500)]
        max_steps: u32,
    },
}

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        EpisodesCommand::Generate(generate_args) => generate(generate_args),
        EpisodesCommand::Check {
            episodes,
            scenes,
            json,
        } => check(&episodes, &scenes, json.as_deref()),
        EpisodesCommand::ImportGoat {
            file,
            scenes,
            out,
            max_steps,
        } => import_goat(&file, &scenes, &out, max_steps),
    }
}

fn generate(args: GenerateArgs) -> anyhow::Result<()> {
    let GenerateArgs {
        scenes,
        count,
        seed,
        out,
        houses,
        scene_dir,
        episode,
    } = args;
    anyhow::ensure!(count > 0, "--count must be at least 1");
    episode.validate()?;
    let scene_list: Vec<Scene> = if scenes == "procedural" {
        let n = houses.unwrap_or(count.min(5)).max(1);
        let dir =
            scene_dir.unwrap_or_else(|| out.parent().unwrap_or(Path::new(".")).join("scenes"));
        let mut list = Vec::new();
        for i in 0..n {
            // The houses and episodes `cgfm eval --seed S` runs (cgfm_eval::seeding).
            let scene = generate_house(&cgfm_eval::seeding::house(seed, i));
            let path = dir.join(format!("{}.json", scene.scene_id));
            write_text(&path, &scene.to_json())?;
            eprintln!("wrote {} ({} objects)", path.display(), scene.objects.len());
            list.push(scene);
        }
        list
    } else {
        crate::scene::read_scene_dir(Path::new(&scenes))?
    };
    let mut episodes = Vec::with_capacity(count);
    for (k, scene) in scene_list.iter().enumerate() {
        let n = count / scene_list.len() + usize::from(k < count % scene_list.len());
        if n == 0 {
            continue;
        }
        let config = cgfm_eval::seeding::episodes(seed, k, episode.subtasks(), episode.max_steps);
        let generated = generate_episodes(scene, n, &config)
            .with_context(|| format!("scene {}", scene.scene_id))?;
        eprintln!("{}: {} episodes", scene.scene_id, generated.len());
        episodes.extend(generated);
    }
    let set = EpisodeSet::new(episodes);
    write_text(&out, &set.to_json())?;
    let subtasks: usize = set.episodes.iter().map(|e| e.tasks.len()).sum();
    println!(
        "wrote {}: {} episodes, {} subtasks",
        out.display(),
        set.episodes.len(),
        subtasks
    );
    Ok(())
}

fn import_goat(file: &Path, scene_dir: &Path, out: &Path, max_steps: u32) -> anyhow::Result<()> {
    use cgfm_scene_import::goat::{GoatOptions, goat_scene_ids, import_goat, parse_goat};
    anyhow::ensure!(max_steps > 0, "--max-steps must be at least 1");
    let name = file.display().to_string();
    let bytes = std::fs::read(file).with_context(|| format!("reading {name}"))?;
    let goat = parse_goat(&name, &bytes)?;
    let mut scenes = std::collections::BTreeMap::new();
    for id in goat_scene_ids(&goat) {
        let path = scene_dir.join(format!("{id}.json"));
        let scene = read_scene(&path).with_context(|| {
            format!("{name} uses scene '{id}' (import it with `cgfm scene import-hm3d`)")
        })?;
        scenes.insert(id, scene);
    }
    let options = GoatOptions {
        max_steps_per_subtask: max_steps,
    };
    let import = import_goat(&name, &goat, &scenes, options)?;
    for line in import.skipped.iter().chain(&import.dropped) {
        eprintln!("{line}");
    }
    anyhow::ensure!(
        !import.episodes.is_empty(),
        "{name}: no episode could be imported ({} skipped)",
        import.skipped.len()
    );
    let set = EpisodeSet::new(import.episodes);
    write_text(out, &set.to_json())?;
    let subtasks: usize = set.episodes.iter().map(|e| e.tasks.len()).sum();
    println!(
        "wrote {}: {} episodes, {subtasks} subtasks ({} of {} episodes skipped, {} subtasks dropped)",
        out.display(),
        set.episodes.len(),
        import.skipped.len(),
        goat.episodes.len(),
        import.dropped.len()
    );
    Ok(())
}

/// Reads and validates an episode file.
pub fn read_episodes(path: &Path) -> anyhow::Result<EpisodeSet> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading episodes {}", path.display()))?;
    EpisodeSet::from_json(&text).with_context(|| format!("episodes {}", path.display()))
}

fn check(episodes_path: &Path, scene_dir: &Path, json: Option<&Path>) -> anyhow::Result<()> {
    let set = read_episodes(episodes_path)?;
    anyhow::ensure!(
        !set.episodes.is_empty(),
        "{} holds no episodes",
        episodes_path.display()
    );
    let mut records = Vec::new();
    let mut current: Option<Simulator> = None;
    for episode in &set.episodes {
        if current
            .as_ref()
            .is_none_or(|s| s.scene().scene_id != episode.scene_id)
        {
            let path = scene_dir.join(format!("{}.json", episode.scene_id));
            let scene = read_scene(&path)?;
            // The oracle never looks at images: a 1x1 camera keeps the check fast.
            let config = SimConfig {
                camera: CameraConfig {
                    width: 1,
                    height: 1,
                    ..CameraConfig::default()
                },
                ..SimConfig::default()
            };
            current = Some(
                Simulator::new(scene, config)
                    .with_context(|| format!("scene {}", path.display()))?,
            );
        }
        let Some(sim) = current.as_mut() else {
            continue;
        };
        let ran = run_oracle(sim, episode.clone())
            .with_context(|| format!("episode {}", episode.episode_id))?;
        records.extend(ran);
    }
    let summary = summarise(&records);
    println!(
        "oracle on {} episodes, {} subtasks (ground-truth greedy, upper-bound check):",
        set.episodes.len(),
        records.len()
    );
    println!("| modality | subtasks | SR | SPL |");
    println!("|---|---|---|---|");
    println!(
        "| all | {} | {:.3} | {:.3} |",
        summary.overall.subtasks, summary.overall.success_rate, summary.overall.spl
    );
    for (modality, r) in &summary.per_modality {
        println!(
            "| {modality} | {} | {:.3} | {:.3} |",
            r.subtasks, r.success_rate, r.spl
        );
    }
    if let Some(path) = json {
        write_text(path, &serde_json::to_string_pretty(&summary)?)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
