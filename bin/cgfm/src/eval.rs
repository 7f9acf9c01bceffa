//! `cgfm eval`: runs GOAT-style lifelong episodes in-process on the embedded simulator
//! with one or all policies and prints SR / SPL like the paper's Table I (issue #5).
//! Deterministic per seed: episodes, detector noise and the agent depend only on it (the
//! worker threads change the order of work, never its results).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::Context;
use cgfm_agent::report::{PolicySummary, SubtaskOutcome, markdown_table};
use cgfm_agent::runner::{SubtaskResult, run_episode_with};
use cgfm_agent::{Policy, seeding};
use cgfm_embed::{EmbedderOptions, ModelPaths, TextEmbedder};
use cgfm_reason::{ReasonerKind, StatsHandle, VlmOptions, VlmStats, build_reasoner};
use cgfm_sim::episode::{Episode, generate_episodes};
use cgfm_sim::generate::generate_house;
use cgfm_sim::scene::Scene;
use indicatif::{ProgressBar, ProgressStyle};

use crate::scene::{write_png, write_text};

#[derive(clap::Args)]
pub struct Args {
    /// Number of episodes (spread round-robin over the scenes).
    #[arg(long, default_value_t = 36)]
    episodes: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// cgfm, nearest-frontier, graph-only, or all (the three on the same episodes).
    #[arg(long, default_value = "cgfm")]
    policy: String,
    /// "procedural", or a directory of scene JSON files.
    #[arg(long, default_value = "procedural")]
    scenes: String,
    /// Procedural only: how many houses (default: min(episodes, 12)).
    #[arg(long)]
    houses: Option<usize>,
    #[arg(long, default_value_t = 5)]
    min_subtasks: usize,
    #[arg(long, default_value_t = 8)]
    max_subtasks: usize,
    /// Step budget per subtask (GOAT-Bench: 500).
    #[arg(long, default_value_t = 500)]
    max_steps: u32,
    /// Write the summary as JSON: one object, or a list of them with --policy all.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write per-subtask PNGs and a Markdown report here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Worker threads (episodes run in parallel; results do not depend on it).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// rule (built-in, offline) or vlm (OpenAI-compatible endpoint, rule fallback; see
    /// docs/reasoning.md).
    #[arg(long, default_value = "rule")]
    reasoner: String,
    /// VLM settings (e.g. config/vlm.toml); without it the defaults apply.
    #[arg(long)]
    vlm_config: Option<PathBuf>,
    /// VLM endpoint, e.g. http://127.0.0.1:8000/v1 (overrides the config's url).
    #[arg(long)]
    vlm_url: Option<String>,
    /// VLM model name as the server knows it (overrides the config's model).
    #[arg(long)]
    vlm_model: Option<String>,
    /// Change one agent tunable for this run, KEY=VALUE (repeatable; `--tune help` lists
    /// them). For tuning runs: the defaults are what the project reports.
    #[arg(long = "tune", value_name = "KEY=VALUE")]
    tune: Vec<String>,
}

/// Applies `--tune KEY=VALUE` settings to the agent's configuration.
fn apply_tunables(config: &mut cgfm_agent::AgentConfig, tune: &[String]) -> anyhow::Result<()> {
    for setting in tune {
        if setting == "help" {
            let lines: Vec<String> = cgfm_agent::AgentConfig::TUNABLES
                .iter()
                .map(|(k, what)| format!("  {k}: {what}"))
                .collect();
            anyhow::bail!(
                "--tune KEY=VALUE, where KEY is one of:\n{}",
                lines.join("\n")
            );
        }
        let (key, value) = setting
            .split_once('=')
            .with_context(|| format!("--tune {setting}: expected KEY=VALUE"))?;
        config
            .set(key.trim(), value.trim())
            .map_err(|e| anyhow::anyhow!("--tune {setting}: {e}"))?;
    }
    Ok(())
}

/// Texts each worker's embedder keeps: a whole run's vocabulary of detection, context
/// and goal texts fits, so the cache is never emptied mid-run.
const EMBEDDING_CACHE_TEXTS: usize = 1 << 16;

fn load_scenes(args: &Args) -> anyhow::Result<Vec<Scene>> {
    if args.scenes == "procedural" {
        let n = args.houses.unwrap_or(args.episodes.min(12)).max(1);
        return Ok((0..n)
            .map(|i| generate_house(&seeding::house(args.seed, i)))
            .collect());
    }
    crate::scene::read_scene_dir(Path::new(&args.scenes))
}

fn make_episodes(args: &Args, scenes: &[Scene]) -> anyhow::Result<Vec<(usize, Episode)>> {
    let mut out = Vec::with_capacity(args.episodes);
    for (k, scene) in scenes.iter().enumerate() {
        let n = args.episodes / scenes.len() + usize::from(k < args.episodes % scenes.len());
        if n == 0 {
            continue;
        }
        let config = seeding::episodes(
            args.seed,
            k,
            (args.min_subtasks, args.max_subtasks),
            args.max_steps,
        );
        let generated = generate_episodes(scene, n, &config)
            .with_context(|| format!("generating episodes for scene {}", scene.scene_id))?;
        out.extend(generated.into_iter().map(|e| (k, e)));
    }
    Ok(out)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    anyhow::ensure!(
        args.min_subtasks >= 1 && args.min_subtasks <= args.max_subtasks,
        "need 1 <= --min-subtasks <= --max-subtasks"
    );
    let policies: Vec<Policy> = if args.policy == "all" {
        Policy::ALL.to_vec()
    } else {
        vec![Policy::from_name(&args.policy).with_context(|| {
            format!(
                "--policy {}: expected cgfm, nearest-frontier, graph-only or all",
                args.policy
            )
        })?]
    };
    let reasoner_kind = ReasonerKind::from_name(&args.reasoner)
        .with_context(|| format!("--reasoner {}: expected rule or vlm", args.reasoner))?;
    let vlm_options = VlmOptions {
        config_path: args.vlm_config.clone(),
        url: args.vlm_url.clone(),
        model: args.vlm_model.clone(),
    };
    let started = Instant::now();
    let threads = args.threads.max(1);
    let model_paths = ModelPaths::discover().context("finding the text embedder")?;
    // One embedder (ONNX Runtime session and cache) per worker: a shared session
    // serialises its calls, and text embedding is about half of an episode's CPU time.
    let embedders: Vec<Arc<TextEmbedder>> = (0..threads)
        .map(|_| {
            TextEmbedder::new(
                &model_paths,
                // One text per ONNX Runtime call: an embedding then never depends on
                // which texts it happened to be batched with, so threads cannot change
                // results.
                EmbedderOptions {
                    max_batch: 1,
                    cache_capacity: EMBEDDING_CACHE_TEXTS,
                    ..EmbedderOptions::default()
                },
            )
            .map(Arc::new)
            .context("loading the text embedder")
        })
        .collect::<anyhow::Result<_>>()?;
    let scenes = load_scenes(&args)?;
    let episodes = make_episodes(&args, &scenes)?;
    let subtasks: usize = episodes.iter().map(|(_, e)| e.tasks.len()).sum();
    eprintln!(
        "eval: {} episodes ({} subtasks) on {} scenes, policies {}, seed {}; setup {:.1} s",
        episodes.len(),
        subtasks,
        scenes.len(),
        policies
            .iter()
            .map(|p| p.name())
            .collect::<Vec<_>>()
            .join(", "),
        args.seed,
        started.elapsed().as_secs_f64()
    );
    let mut config = seeding::run_config(args.seed);
    apply_tunables(&mut config.agent, &args.tune)?;
    // Fail before the run on a bad config or prompt file, not once per episode.
    build_reasoner(reasoner_kind, &vlm_options, config.rule).context("setting up the reasoner")?;
    let vlm_stats: Mutex<Vec<(Policy, StatsHandle)>> = Mutex::new(Vec::new());
    let pictures = args.out.is_some();

    let jobs: Vec<(Policy, usize)> = policies
        .iter()
        .flat_map(|&p| (0..episodes.len()).map(move |e| (p, e)))
        .collect();
    let progress = ProgressBar::new(jobs.len() as u64);
    progress.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} episodes {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let results: Mutex<Vec<Option<anyhow::Result<Vec<SubtaskResult>>>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    // Longest episodes first, so that the workers finish together.
    let mut schedule: Vec<usize> = (0..episodes.len()).collect();
    schedule.sort_by_key(|&e| std::cmp::Reverse(episodes[e].1.tasks.len()));
    let next = AtomicUsize::new(0);
    std::thread::scope(|scope| {
        for embedder in &embedders {
            let (jobs, episodes, scenes, config, schedule) =
                (&jobs, &episodes, &scenes, &config, &schedule);
            let (results, next, progress, vlm_stats, vlm_options) =
                (&results, &next, &progress, &vlm_stats, &vlm_options);
            // A worker takes a whole episode and runs every policy on it in turn: its
            // embedder's cache then serves the texts the policies share (same house).
            scope.spawn(move || {
                while let Some(&e) = schedule.get(next.fetch_add(1, Ordering::Relaxed)) {
                    for (i, &(policy, _)) in jobs.iter().enumerate().filter(|(_, (_, je))| *je == e)
                    {
                        let (scene_index, episode) = &episodes[e];
                        let result = build_reasoner(reasoner_kind, vlm_options, config.rule)
                            .context("setting up the reasoner")
                            .and_then(|built| {
                                if let (Some(stats), Ok(mut all)) =
                                    (built.vlm_stats, vlm_stats.lock())
                                {
                                    all.push((policy, stats));
                                }
                                run_episode_with(
                                    &scenes[*scene_index],
                                    episode,
                                    policy,
                                    embedder,
                                    config,
                                    pictures,
                                    built.reasoner,
                                )
                                .map_err(anyhow::Error::from)
                            })
                            .with_context(|| {
                                format!("{} on episode {}", policy.name(), episode.episode_id)
                            });
                        if let Ok(mut slots) = results.lock() {
                            slots[i] = Some(result);
                        }
                        progress.set_message(policy.name());
                        progress.inc(1);
                    }
                }
            });
        }
    });
    progress.finish_and_clear();
    let (hits, misses) = embedders.iter().fold((0, 0), |(h, m), e| {
        let stats = e.cache_stats();
        (h + stats.hits, m + stats.misses)
    });
    eprintln!("eval: text embeddings {misses} computed, {hits} from the cache");
    let slots = results
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a worker thread panicked"))?;
    let mut per_policy: Vec<(Policy, Vec<SubtaskResult>)> =
        policies.iter().map(|&p| (p, Vec::new())).collect();
    for (slot, &(policy, _)) in slots.into_iter().zip(&jobs) {
        let result = slot.context("an episode was not run")??;
        if let Some((_, list)) = per_policy.iter_mut().find(|(p, _)| *p == policy) {
            list.extend(result);
        }
    }
    let summaries: Vec<PolicySummary> = per_policy
        .iter()
        .map(|(p, results)| {
            let outcomes: Vec<SubtaskOutcome> = results.iter().map(|r| r.outcome.clone()).collect();
            PolicySummary::new(p.name(), episodes.len(), &outcomes)
        })
        .collect();
    let mut table = markdown_table(&summaries);
    // Per policy: the VLM's calls, latency, tokens and fallbacks over all its episodes.
    let mut vlm_per_policy: Vec<(Policy, VlmStats)> = Vec::new();
    if reasoner_kind == ReasonerKind::Vlm {
        let handles = vlm_stats
            .into_inner()
            .map_err(|_| anyhow::anyhow!("a worker thread panicked"))?;
        for &policy in &policies {
            let mut merged = VlmStats::default();
            for (_, h) in handles.iter().filter(|(p, _)| *p == policy) {
                merged.merge(&h.snapshot());
            }
            table.push_str(&format!(
                "\n{} — {}",
                policy.name(),
                merged.summary().markdown()
            ));
            vlm_per_policy.push((policy, merged));
        }
    }
    println!("{table}");
    println!(
        "{} episodes, {} subtasks per policy, seed {}, {:.1} s",
        episodes.len(),
        subtasks,
        args.seed,
        started.elapsed().as_secs_f64()
    );
    if let Some(path) = &args.json {
        // With the VLM reasoner each policy object gains a "vlm" summary.
        let mut values: Vec<serde_json::Value> = summaries
            .iter()
            .map(serde_json::to_value)
            .collect::<Result<_, _>>()?;
        for (value, (_, stats)) in values.iter_mut().zip(&vlm_per_policy) {
            if let Some(object) = value.as_object_mut() {
                object.insert("vlm".into(), serde_json::to_value(stats.summary())?);
            }
        }
        let text = if values.len() == 1 && args.policy != "all" {
            serde_json::to_string_pretty(&values[0])?
        } else {
            serde_json::to_string_pretty(&values)?
        };
        write_text(path, &text)?;
    }
    if let Some(dir) = &args.out {
        write_report(dir, &args, &table, &per_policy)?;
        eprintln!("eval: report and pictures in {}", dir.display());
    }
    Ok(())
}

fn write_report(
    dir: &Path,
    args: &Args,
    table: &str,
    per_policy: &[(Policy, Vec<SubtaskResult>)],
) -> anyhow::Result<()> {
    let mut md = format!(
        "# cgfm eval\n\n`cgfm eval --episodes {} --seed {} --policy {} --scenes {}`\n\n{table}\n",
        args.episodes, args.seed, args.policy, args.scenes
    );
    md.push_str(
        "Pictures: grey unknown, white free, black obstacles, orange the field S(x|q) \
         (cgfm only), green dots relevant nodes, black dots rejected nodes, blue the \
         trajectory (green start, red end), magenta the goal's viewpoints.\n",
    );
    for (policy, results) in per_policy {
        md.push_str(&format!("\n## {}\n\n", policy.name()));
        md.push_str("| episode | subtask | modality | goal | result | SPL | actions | path m | shortest m | end | picture |\n|---|---:|---|---|---|---:|---:|---:|---:|---|---|\n");
        for r in results {
            let o = &r.outcome;
            let name = format!(
                "{}/{}_{:02}_{}_{}.png",
                policy.name(),
                o.episode_id,
                o.subtask_index,
                o.modality.name(),
                if o.success { "ok" } else { "fail" }
            );
            if let Some(canvas) = &r.picture {
                write_png(&dir.join(&name), canvas)?;
            }
            md.push_str(&format!(
                "| {} | {} | {} | {} | {} | {:.2} | {} | {:.1} | {:.1} | {} | [png]({}) |\n",
                o.episode_id,
                o.subtask_index,
                o.modality.name(),
                o.goal.replace('|', "/"),
                if o.success { "success" } else { "failure" },
                o.spl,
                o.actions,
                o.path_m,
                o.shortest_m,
                o.end_reason.replace('|', "/"),
                name
            ));
        }
        md.push_str("\nDecision memory at the end of each subtask:\n\n");
        for r in results {
            md.push_str(&format!(
                "- {} #{}: {}\n",
                r.outcome.episode_id,
                r.outcome.subtask_index,
                r.notes.join("; ")
            ));
        }
    }
    write_text(&dir.join("report.md"), &md)
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        eval: Args,
    }

    fn eval_json(threads: usize, dir: &Path) -> String {
        let json = dir.join(format!("threads{threads}.json"));
        let cli = Cli::parse_from([
            "eval",
            "--episodes",
            "2",
            "--houses",
            "1",
            "--seed",
            "3",
            "--policy",
            "all",
            "--min-subtasks",
            "2",
            "--max-subtasks",
            "2",
            "--max-steps",
            "60",
            "--threads",
            &threads.to_string(),
            "--json",
            json.to_str().expect("utf-8 path"),
        ]);
        run(cli.eval).expect("eval runs");
        std::fs::read_to_string(&json).expect("json written")
    }

    /// Episodes run on worker threads, each with its own embedder, in any order: the
    /// summary must not depend on how many workers there were.
    #[test]
    fn one_and_two_workers_give_identical_json() {
        let dir = std::env::temp_dir().join(format!("cgfm-eval-threads-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let one = eval_json(1, &dir);
        let two = eval_json(2, &dir);
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(one, two);
        let parsed: serde_json::Value = serde_json::from_str(&one).expect("json");
        let policies = parsed.as_array().expect("a list with --policy all");
        assert_eq!(policies.len(), 3);
        assert!(
            policies
                .iter()
                .all(|p| p["subtasks"].as_u64() == Some(4) && p["episodes"].as_u64() == Some(2)),
            "{one}"
        );
    }
}
