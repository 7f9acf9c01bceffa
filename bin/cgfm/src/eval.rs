//! `cgfm eval`: runs GOAT-style lifelong episodes in-process on the embedded simulator
//! with one or all policies and prints SR / SPL like the paper's Table I (docs/agent.md).
//! Deterministic per seed: episodes, detector noise and the agent depend only on it (the
//! worker threads change the order of work, never its results). With several seeds
//! (`--seeds 1-5`) each seed's run is exactly the one `--seed S` makes; the summary adds
//! mean ± sd over seeds and the paired differences cgfm − each other policy.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::Context;
use cgfm_agent::Policy;
use cgfm_embed::{CacheStats, EmbedderOptions, ModelPaths, TextEmbedder};
use cgfm_eval::report::{
    EpisodeQuality, FailureBreakdown, PairedComparison, PolicySpread, PolicySummary, SeededOutcome,
    StopMiss, graph_quality_lines, markdown_paired_table, markdown_spread_table, markdown_table,
};
use cgfm_eval::runner::{EpisodeRun, RunConfig, SubtaskResult, run_episode_full};
use cgfm_eval::seeding;
use cgfm_eval::stats::{BOOTSTRAP_RESAMPLES, CONFIDENCE};
use cgfm_reason::{ReasonerKind, StatsHandle, VlmOptions, VlmStats, build_reasoner};
use cgfm_sim::episode::{Episode, generate_episodes};
use cgfm_sim::furniture::FurnitureShapes;
use cgfm_sim::generate::{HouseSize, generate_house};
use cgfm_sim::scene::Scene;
use indicatif::{ProgressBar, ProgressStyle};

use crate::episode_args::EpisodeShape;
use crate::scene::{write_png, write_text};

/// Benchmark seeds as given to `--seeds`: "1,2,3", "1-5", "1-3,7" (in that order, no
/// repeats).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SeedList(pub Vec<u64>);

/// More seeds than any evaluation would run: a typo such as "1-10000000" fails fast.
const MAX_SEEDS: u64 = 10_000;

pub(crate) fn parse_seeds(text: &str) -> Result<SeedList, String> {
    let mut seeds: Vec<u64> = Vec::new();
    for part in text.split(',').map(str::trim) {
        let number = |s: &str| {
            s.trim().parse::<u64>().map_err(|_| {
                format!("'{s}' in '{text}' is not a seed (expected e.g. 1,2,3 or 1-5)")
            })
        };
        let (first, last) = match part.split_once('-') {
            Some((a, b)) => (number(a)?, number(b)?),
            None => {
                let n = number(part)?;
                (n, n)
            }
        };
        if first > last {
            return Err(format!("range '{part}' runs backwards"));
        }
        if last - first >= MAX_SEEDS || seeds.len() as u64 + (last - first) >= MAX_SEEDS {
            return Err(format!("more than {MAX_SEEDS} seeds in '{text}'"));
        }
        for seed in first..=last {
            if seeds.contains(&seed) {
                return Err(format!("seed {seed} is given twice in '{text}'"));
            }
            seeds.push(seed);
        }
    }
    Ok(SeedList(seeds))
}

pub(crate) fn parse_furniture(text: &str) -> Result<FurnitureShapes, String> {
    FurnitureShapes::from_name(text).ok_or_else(|| format!("'{text}': expected box or mesh"))
}

fn parse_house_size(text: &str) -> Result<HouseSize, String> {
    HouseSize::from_name(text).ok_or_else(|| format!("'{text}': expected small, medium or large"))
}

#[derive(clap::Args)]
pub struct Args {
    /// Number of episodes per seed (spread round-robin over the scenes).
    #[arg(long, default_value_t = 36)]
    episodes: usize,
    /// The benchmark seed [default: 1].
    #[arg(long, conflicts_with = "seeds")]
    seed: Option<u64>,
    /// Several seeds, e.g. 1,2,3 or 1-5 or 1-3,7: each seed's run as --seed makes it,
    /// then mean ± sd over seeds and paired differences between the policies.
    #[arg(long, value_parser = parse_seeds)]
    seeds: Option<SeedList>,
    /// cgfm, nearest-frontier, graph-only, or all (the three on the same episodes).
    #[arg(long, default_value = "cgfm")]
    policy: String,
    /// "procedural", or a directory of scene JSON files.
    #[arg(long, default_value = "procedural")]
    scenes: String,
    /// Evaluate the episodes of this file (e.g. from `cgfm episodes import-goat`) instead
    /// of generating them: every seed runs the same episodes (the seed still drives the
    /// detector noise and the agent); needs `--scenes DIR` with `<scene_id>.json` for
    /// each of them. `--episodes`, `--houses` and the subtask range do not apply.
    #[arg(long, conflicts_with = "houses")]
    episodes_file: Option<PathBuf>,
    /// Procedural only: how many houses per seed (default: min(episodes, 12)).
    #[arg(long)]
    houses: Option<usize>,
    /// Procedural only: small (5–7 rooms on a hallway), medium (8–11 rooms, 120–200 m²)
    /// or large (12–20 rooms, several corridors, 200–400 m²).
    #[arg(long, default_value = "small", value_parser = parse_house_size)]
    house_size: HouseSize,
    /// Procedural only: box (every object its box) or mesh (tables and desks on legs,
    /// chairs, sofas with a seat and a back, round lamps, plants and bins; docs/simulator.md).
    #[arg(long, default_value = "box", value_parser = parse_furniture)]
    furniture: FurnitureShapes,
    #[command(flatten)]
    episode: EpisodeShape,
    /// Write the summary as JSON: with one seed one object, or a list of them with
    /// --policy all; with several seeds an object with seeds, per_seed, policies and
    /// paired.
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
fn apply_tunables(
    config: &mut cgfm_eval::runner::RunConfig,
    tune: &[String],
) -> anyhow::Result<()> {
    for setting in tune {
        if setting == "help" {
            let lines: Vec<String> = cgfm_agent::AgentConfig::TUNABLES
                .iter()
                .chain(cgfm_agent::RuleConfig::TUNABLES)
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
        let (key, value) = (key.trim(), value.trim());
        if key.starts_with("rule-") {
            config.rule.set(key, value)
        } else {
            config.agent.set(key, value)
        }
        .map_err(|e| anyhow::anyhow!("--tune {setting}: {e}"))?;
    }
    Ok(())
}

impl Args {
    fn seeds(&self) -> Vec<u64> {
        match &self.seeds {
            Some(list) => list.0.clone(),
            None => vec![self.seed.unwrap_or(1)],
        }
    }

    /// The seeds as the user would type them back.
    fn seeds_text(&self) -> String {
        self.seeds()
            .iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(",")
    }
}

/// Texts each worker's embedder keeps: a whole run's vocabulary of detection, context
/// and goal texts fits, so the cache is never emptied mid-run.
const EMBEDDING_CACHE_TEXTS: usize = 1 << 16;

fn load_scenes(args: &Args, seed: u64) -> anyhow::Result<Vec<Scene>> {
    if args.scenes == "procedural" {
        let n = args.houses.unwrap_or(args.episodes.min(12)).max(1);
        return Ok((0..n)
            .map(|i| {
                let mut house = generate_house(&seeding::house_sized(seed, i, args.house_size));
                args.furniture.apply(&mut house);
                house
            })
            .collect());
    }
    crate::scene::read_scene_dir(Path::new(&args.scenes))
}

/// The episodes of `--episodes-file`, each with the index of its scene in `scenes`.
fn file_episodes(path: &Path, scenes: &[Scene]) -> anyhow::Result<Vec<(usize, Episode)>> {
    let set = crate::episodes::read_episodes(path)?;
    anyhow::ensure!(
        !set.episodes.is_empty(),
        "{} holds no episodes",
        path.display()
    );
    set.episodes
        .into_iter()
        .map(|e| {
            let k = scenes
                .iter()
                .position(|s| s.scene_id == e.scene_id)
                .with_context(|| {
                    format!(
                        "{}: episode '{}' is for scene '{}', which --scenes does not hold",
                        path.display(),
                        e.episode_id,
                        e.scene_id
                    )
                })?;
            e.check_scene(&scenes[k])
                .with_context(|| format!("episodes {}", path.display()))?;
            Ok((k, e))
        })
        .collect()
}

fn make_episodes(
    args: &Args,
    seed: u64,
    scenes: &[Scene],
) -> anyhow::Result<Vec<(usize, Episode)>> {
    if let Some(path) = &args.episodes_file {
        return file_episodes(path, scenes);
    }
    let mut out = Vec::with_capacity(args.episodes);
    for (k, scene) in scenes.iter().enumerate() {
        let n = args.episodes / scenes.len() + usize::from(k < args.episodes % scenes.len());
        if n == 0 {
            continue;
        }
        let config = seeding::episodes(seed, k, args.episode.subtasks(), args.episode.max_steps);
        let generated = generate_episodes(scene, n, &config)
            .with_context(|| format!("generating episodes for scene {}", scene.scene_id))?;
        out.extend(generated.into_iter().map(|e| (k, e)));
    }
    Ok(out)
}

/// One seed's houses, episodes and run settings, exactly as a `--seed S` run makes them.
struct SeedSetup {
    seed: u64,
    scenes: Vec<Scene>,
    episodes: Vec<(usize, Episode)>,
    config: RunConfig,
}

/// One seed's results: per policy (in the order of `policies`) its subtasks and the
/// graph quality of each episode, in episode order.
struct SeedResults {
    seed: u64,
    episodes: usize,
    per_policy: Vec<(Policy, Vec<SubtaskResult>, Vec<EpisodeQuality>)>,
}

/// The report's "end" column: the end reason and, for a failed stop, where it was.
fn end_text(o: &cgfm_eval::report::SubtaskOutcome) -> String {
    let reason = o.end_reason.replace('|', "/");
    match o.stop_miss {
        Some(StopMiss::BesideGoal { viewpoint_m }) => {
            format!("{reason} — beside the goal, {viewpoint_m:.2} m from a viewpoint")
        }
        Some(StopMiss::WrongObject { viewpoint_m }) => {
            format!("{reason} — at another object, {viewpoint_m:.2} m from a viewpoint")
        }
        None => reason,
    }
}

/// One line per policy: what its failures over every seed have in common.
fn failure_lines(runs: &[SeedResults]) -> String {
    let Some(first) = runs.first() else {
        return String::new();
    };
    let mut lines = String::new();
    for (k, (policy, _, _)) in first.per_policy.iter().enumerate() {
        let breakdown = FailureBreakdown::of(
            runs.iter()
                .flat_map(|run| run.per_policy[k].1.iter().map(|r| &r.outcome)),
        );
        lines.push_str(&format!(
            "failures — {}: {}\n",
            policy.name(),
            breakdown.line()
        ));
    }
    lines
}

impl SeedResults {
    fn summaries(&self) -> Vec<PolicySummary> {
        self.per_policy
            .iter()
            .map(|(p, results, quality)| {
                let outcomes: Vec<_> = results.iter().map(|r| r.outcome.clone()).collect();
                PolicySummary::new(p.name(), self.episodes, &outcomes).with_quality(quality)
            })
            .collect()
    }
}

/// cgfm − each other policy, on the subtasks of `runs` (paired by seed, episode,
/// subtask); empty without cgfm or without another policy.
fn paired_comparisons(policies: &[Policy], runs: &[&SeedResults]) -> Vec<PairedComparison> {
    let outcomes = |policy: Policy| -> Vec<SeededOutcome> {
        runs.iter()
            .flat_map(|run| {
                run.per_policy
                    .iter()
                    .filter(move |(p, _, _)| *p == policy)
                    .flat_map(move |(_, results, _)| {
                        results.iter().map(move |r| SeededOutcome {
                            seed: run.seed,
                            outcome: r.outcome.clone(),
                        })
                    })
            })
            .collect()
    };
    if !policies.contains(&Policy::Cgfm) {
        return Vec::new();
    }
    let reference = outcomes(Policy::Cgfm);
    policies
        .iter()
        .filter(|&&p| p != Policy::Cgfm)
        .map(|&p| PairedComparison::of(Policy::Cgfm.name(), &reference, p.name(), &outcomes(p)))
        .collect()
}

pub(crate) fn paired_heading(comparisons: &[PairedComparison]) -> String {
    let pairs = comparisons.first().map_or(0, |c| c.overall.sr.n);
    format!(
        "Paired differences (percentage points; subtasks paired by seed, episode and \
         subtask; {:.0} % percentile bootstrap interval, {BOOTSTRAP_RESAMPLES} resamples of \
         the {pairs} pairs):\n\n",
        100.0 * CONFIDENCE
    )
}

/// A seed's per-policy JSON: today's single-seed list, each policy object with its VLM
/// summary (VLM runs) and, for the policies other than cgfm, its paired comparison.
fn seed_json(
    summaries: &[PolicySummary],
    vlm: &[(Policy, VlmStats)],
    paired: &[PairedComparison],
) -> anyhow::Result<Vec<serde_json::Value>> {
    let mut values: Vec<serde_json::Value> = summaries
        .iter()
        .map(serde_json::to_value)
        .collect::<Result<_, _>>()?;
    for value in &mut values {
        let Some(object) = value.as_object_mut() else {
            continue;
        };
        let name = object
            .get("policy")
            .and_then(|p| p.as_str())
            .unwrap_or_default()
            .to_owned();
        if let Some((_, stats)) = vlm.iter().find(|(p, _)| p.name() == name) {
            object.insert("vlm".into(), serde_json::to_value(stats.summary())?);
        }
        if let Some(comparison) = paired.iter().find(|c| c.baseline == name) {
            object.insert("paired".into(), serde_json::to_value(comparison)?);
        }
    }
    Ok(values)
}

/// Per policy: the VLM statistics of the given seeds' episodes, merged.
fn merged_vlm(
    policies: &[Policy],
    handles: &[(usize, Policy, StatsHandle)],
    seeds: &[usize],
) -> Vec<(Policy, VlmStats)> {
    policies
        .iter()
        .map(|&policy| {
            let mut merged = VlmStats::default();
            for (_, _, h) in handles
                .iter()
                .filter(|(s, p, _)| *p == policy && seeds.contains(s))
            {
                merged.merge(&h.snapshot());
            }
            (policy, merged)
        })
        .collect()
}

fn vlm_lines(vlm: &[(Policy, VlmStats)]) -> String {
    vlm.iter()
        .map(|(policy, stats)| format!("\n{} — {}", policy.name(), stats.summary().markdown()))
        .collect()
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    anyhow::ensure!(
        args.episodes_file.is_none() || args.scenes != "procedural",
        "--episodes-file needs --scenes DIR (the scenes its episodes name)"
    );
    args.episode.validate()?;
    let seeds = args.seeds();
    anyhow::ensure!(!seeds.is_empty(), "--seeds: no seed given");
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
    // One embedder for all workers: one ONNX Runtime session each, so they embed at the
    // same time (text embedding is a quarter of an episode's CPU time), and one cache,
    // so a text is embedded once per run, not once per worker.
    let embedder = Arc::new(
        TextEmbedder::new(
            &model_paths,
            // One text per ONNX Runtime call: an embedding then never depends on which
            // texts it happened to be batched with, nor on which worker embedded it
            // first, so threads cannot change results.
            EmbedderOptions {
                max_batch: 1,
                cache_capacity: EMBEDDING_CACHE_TEXTS,
                sessions: threads,
                ..EmbedderOptions::default()
            },
        )
        .context("loading the text embedder")?,
    );
    let setups: Vec<SeedSetup> = seeds
        .iter()
        .map(|&seed| {
            let scenes = load_scenes(&args, seed)?;
            let episodes = make_episodes(&args, seed, &scenes)?;
            let mut config = seeding::run_config(seed);
            apply_tunables(&mut config, &args.tune)?;
            Ok(SeedSetup {
                seed,
                scenes,
                episodes,
                config,
            })
        })
        .collect::<anyhow::Result<_>>()?;
    let subtasks: usize = setups
        .iter()
        .flat_map(|s| &s.episodes)
        .map(|(_, e)| e.tasks.len())
        .sum();
    let episode_count: usize = setups.iter().map(|s| s.episodes.len()).sum();
    eprintln!(
        "eval: {} episodes ({} subtasks) on {} scenes, policies {}, {} {}; setup {:.1} s",
        episode_count,
        subtasks,
        setups.iter().map(|s| s.scenes.len()).sum::<usize>(),
        policies
            .iter()
            .map(|p| p.name())
            .collect::<Vec<_>>()
            .join(", "),
        if seeds.len() == 1 { "seed" } else { "seeds" },
        args.seeds_text(),
        started.elapsed().as_secs_f64()
    );
    if !args.tune.is_empty() {
        eprintln!("eval: tuned {}", args.tune.join(" "));
    }
    // Fail before the run on a bad config or prompt file, not once per episode.
    build_reasoner(reasoner_kind, &vlm_options, setups[0].config.rule)
        .context("setting up the reasoner")?;
    // (seed index, policy, handle) of every VLM reasoner built.
    let vlm_stats: Mutex<Vec<(usize, Policy, StatsHandle)>> = Mutex::new(Vec::new());
    let pictures = args.out.is_some();

    // One job per (seed, episode); a worker runs every policy on it.
    let jobs: Vec<(usize, usize)> = setups
        .iter()
        .enumerate()
        .flat_map(|(s, setup)| (0..setup.episodes.len()).map(move |e| (s, e)))
        .collect();
    let progress = ProgressBar::new((jobs.len() * policies.len()) as u64);
    progress.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} episodes {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    type Slot = Option<anyhow::Result<EpisodeRun>>;
    // results[job][policy]
    let results: Mutex<Vec<Vec<Slot>>> = Mutex::new(
        (0..jobs.len())
            .map(|_| (0..policies.len()).map(|_| None).collect())
            .collect(),
    );
    // Longest episodes first, so that the workers finish together (a stable sort: ties
    // keep seed and episode order).
    let mut schedule: Vec<usize> = (0..jobs.len()).collect();
    schedule.sort_by_key(|&j| {
        let (s, e) = jobs[j];
        std::cmp::Reverse(setups[s].episodes[e].1.tasks.len())
    });
    let next = AtomicUsize::new(0);
    std::thread::scope(|scope| {
        for _ in 0..threads {
            let embedder = &embedder;
            let (jobs, setups, schedule, policies) = (&jobs, &setups, &schedule, &policies);
            let (results, next, progress, vlm_stats, vlm_options) =
                (&results, &next, &progress, &vlm_stats, &vlm_options);
            // A worker takes a whole episode and runs every policy on it in turn.
            scope.spawn(move || {
                while let Some(&j) = schedule.get(next.fetch_add(1, Ordering::Relaxed)) {
                    let (s, e) = jobs[j];
                    let setup = &setups[s];
                    let (scene_index, episode) = &setup.episodes[e];
                    for (k, &policy) in policies.iter().enumerate() {
                        let result = build_reasoner(reasoner_kind, vlm_options, setup.config.rule)
                            .context("setting up the reasoner")
                            .and_then(|built| {
                                if let (Some(stats), Ok(mut all)) =
                                    (built.vlm_stats, vlm_stats.lock())
                                {
                                    all.push((s, policy, stats));
                                }
                                run_episode_full(
                                    &setup.scenes[*scene_index],
                                    episode,
                                    policy,
                                    embedder,
                                    &setup.config,
                                    pictures,
                                    built.reasoner,
                                )
                                .map_err(anyhow::Error::from)
                            })
                            .with_context(|| {
                                format!(
                                    "{} on episode {} (seed {})",
                                    policy.name(),
                                    episode.episode_id,
                                    setup.seed
                                )
                            });
                        if let Ok(mut slots) = results.lock() {
                            slots[j][k] = Some(result);
                        }
                        progress.set_message(policy.name());
                        progress.inc(1);
                    }
                }
            });
        }
    });
    progress.finish_and_clear();
    let CacheStats { hits, misses, .. } = embedder.cache_stats();
    eprintln!("eval: text embeddings {misses} computed, {hits} from the cache");
    let slots = results
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a worker thread panicked"))?;
    let mut runs: Vec<SeedResults> = setups
        .iter()
        .map(|setup| SeedResults {
            seed: setup.seed,
            episodes: setup.episodes.len(),
            per_policy: policies
                .iter()
                .map(|&p| (p, Vec::new(), Vec::new()))
                .collect(),
        })
        .collect();
    // Jobs are in (seed, episode) order: each list fills in episode order.
    for (row, &(s, _)) in slots.into_iter().zip(&jobs) {
        for (slot, (_, results, quality)) in row.into_iter().zip(&mut runs[s].per_policy) {
            let run = slot.context("an episode was not run")??;
            results.extend(run.subtasks);
            quality.push(run.quality);
        }
    }
    let vlm_handles = vlm_stats
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a worker thread panicked"))?;
    let vlm_for = |seed_indices: &[usize]| {
        if reasoner_kind == ReasonerKind::Vlm {
            merged_vlm(&policies, &vlm_handles, seed_indices)
        } else {
            Vec::new()
        }
    };

    let per_seed_summaries: Vec<Vec<PolicySummary>> =
        runs.iter().map(SeedResults::summaries).collect();
    let per_seed_paired: Vec<Vec<PairedComparison>> = runs
        .iter()
        .map(|run| paired_comparisons(&policies, &[run]))
        .collect();
    let all_seeds: Vec<usize> = (0..runs.len()).collect();
    let table = if runs.len() == 1 {
        let mut table = markdown_table(&per_seed_summaries[0]);
        table.push('\n');
        table.push_str(&graph_quality_lines(&per_seed_summaries[0]));
        if !per_seed_paired[0].is_empty() {
            table.push('\n');
            table.push_str(&paired_heading(&per_seed_paired[0]));
            table.push_str(&markdown_paired_table(&per_seed_paired[0]));
        }
        table.push_str(&vlm_lines(&vlm_for(&all_seeds)));
        table
    } else {
        let mut table = String::new();
        for (run, summaries) in runs.iter().zip(&per_seed_summaries) {
            table.push_str(&format!("### seed {}\n\n", run.seed));
            table.push_str(&markdown_table(summaries));
            table.push('\n');
        }
        table.push_str(&format!(
            "### over {} seeds ({}): mean ± sd over seeds\n\n",
            runs.len(),
            args.seeds_text()
        ));
        let spreads = spreads(&policies, &runs, &per_seed_summaries);
        table.push_str(&markdown_spread_table(&spreads));
        table.push('\n');
        for s in &spreads {
            if let Some(q) = &s.graph_quality {
                table.push_str(&format!("graph quality — {}: {}\n", s.policy, q.line()));
            }
        }
        let paired = paired_comparisons(&policies, &runs.iter().collect::<Vec<_>>());
        if !paired.is_empty() {
            table.push('\n');
            table.push_str(&paired_heading(&paired));
            table.push_str(&markdown_paired_table(&paired));
        }
        table.push_str(&vlm_lines(&vlm_for(&all_seeds)));
        table
    };
    println!("{table}");
    println!("{}", failure_lines(&runs));
    println!(
        "{} episodes, {} subtasks per policy, {} {}, {:.1} s",
        episode_count,
        subtasks,
        if seeds.len() == 1 { "seed" } else { "seeds" },
        args.seeds_text(),
        started.elapsed().as_secs_f64()
    );
    if let Some(path) = &args.json {
        let text = if runs.len() == 1 {
            let values = seed_json(&per_seed_summaries[0], &vlm_for(&[0]), &per_seed_paired[0])?;
            if values.len() == 1 && args.policy != "all" {
                serde_json::to_string_pretty(&values[0])?
            } else {
                serde_json::to_string_pretty(&values)?
            }
        } else {
            let per_seed = (0..runs.len())
                .map(|i| seed_json(&per_seed_summaries[i], &vlm_for(&[i]), &per_seed_paired[i]))
                .collect::<anyhow::Result<Vec<_>>>()?;
            let vlm = vlm_for(&all_seeds);
            let mut policies_json = Vec::new();
            for spread in spreads(&policies, &runs, &per_seed_summaries) {
                let mut value = serde_json::to_value(&spread)?;
                if let (Some(object), Some((_, stats))) = (
                    value.as_object_mut(),
                    vlm.iter().find(|(p, _)| p.name() == spread.policy),
                ) {
                    object.insert("vlm".into(), serde_json::to_value(stats.summary())?);
                }
                policies_json.push(value);
            }
            let paired = paired_comparisons(&policies, &runs.iter().collect::<Vec<_>>());
            serde_json::to_string_pretty(&serde_json::json!({
                "seeds": seeds,
                "per_seed": per_seed,
                "policies": policies_json,
                "paired": paired,
            }))?
        };
        write_text(path, &text)?;
    }
    if let Some(dir) = &args.out {
        write_report(dir, &args, &table, &runs)?;
        eprintln!("eval: report and pictures in {}", dir.display());
    }
    Ok(())
}

/// Per policy: mean ± sd over the seeds, graph quality over all their episodes.
fn spreads(
    policies: &[Policy],
    runs: &[SeedResults],
    per_seed_summaries: &[Vec<PolicySummary>],
) -> Vec<PolicySpread> {
    policies
        .iter()
        .enumerate()
        .map(|(k, _)| {
            let rows: Vec<&PolicySummary> = per_seed_summaries.iter().map(|s| &s[k]).collect();
            let quality: Vec<EpisodeQuality> = runs
                .iter()
                .flat_map(|r| r.per_policy[k].2.iter().copied())
                .collect();
            PolicySpread::over(&rows).with_quality(&quality)
        })
        .collect()
}

fn write_report(dir: &Path, args: &Args, table: &str, runs: &[SeedResults]) -> anyhow::Result<()> {
    let several = runs.len() > 1;
    let seed_flag = if several {
        format!("--seeds {}", args.seeds_text())
    } else {
        format!("--seed {}", args.seeds_text())
    };
    let mut md = match &args.episodes_file {
        Some(file) => format!(
            "# cgfm eval\n\n`cgfm eval --episodes-file {} {seed_flag} --policy {} --scenes {}`\n\n{table}\n",
            file.display(),
            args.policy,
            args.scenes
        ),
        None => format!(
            "# cgfm eval\n\n`cgfm eval --episodes {} {seed_flag} --policy {} --scenes {} --house-size {} --furniture {}`\n\n{table}\n",
            args.episodes,
            args.policy,
            args.scenes,
            args.house_size.name(),
            args.furniture.name()
        ),
    };
    md.push_str(
        "Pictures (legend under each map): grey unknown, white free, black obstacles, \
         orange the field S(x|q) (cgfm only); graph nodes as dots ringed in white: green \
         relevant to the goal, gold verified as the goal, black rejected for it, lavender \
         the others; blue the trajectory from the cyan start to the red end; ground \
         truth, never shown to the agent: the goal's true instances outlined in purple, \
         their viewpoints in magenta.\n\n\
         Kinds: a subtask is *retrieve* if, when it started, a node of the agent's graph \
         lay on one of the goal's instances (within 0.3 m of its footprint and of its \
         height range), else *explore*. Graph quality compares the final graph with the \
         scene: nodes per object seen (assigned nodes / objects with a node), label \
         agreement (assigned nodes labelled with their object's category), unassigned \
         share (nodes on no object).\n",
    );
    let policies: Vec<Policy> = runs
        .first()
        .map(|r| r.per_policy.iter().map(|(p, _, _)| *p).collect())
        .unwrap_or_default();
    for (k, policy) in policies.iter().enumerate() {
        md.push_str(&format!("\n## {}\n\n", policy.name()));
        md.push_str("| seed | episode | subtask | modality | kind | goal | result | SPL | actions | path m | shortest m | end | picture |\n|---:|---|---:|---|---|---|---|---:|---:|---:|---:|---|---|\n");
        for run in runs {
            for r in &run.per_policy[k].1 {
                let o = &r.outcome;
                let folder = if several {
                    format!("seed{}/{}", run.seed, policy.name())
                } else {
                    policy.name().to_owned()
                };
                let name = format!(
                    "{folder}/{}_{:02}_{}_{}.png",
                    o.episode_id,
                    o.subtask_index,
                    o.modality.name(),
                    if o.success { "ok" } else { "fail" }
                );
                if let Some(canvas) = &r.picture {
                    write_png(&dir.join(&name), canvas)?;
                }
                md.push_str(&format!(
                    "| {} | {} | {} | {} | {} | {} | {} | {:.2} | {} | {:.1} | {:.1} | {} | [png]({}) |\n",
                    run.seed,
                    o.episode_id,
                    o.subtask_index,
                    o.modality.name(),
                    o.kind.map_or("-", |k| k.name()),
                    o.goal.replace('|', "/"),
                    if o.success { "success" } else { "failure" },
                    o.spl,
                    o.actions,
                    o.path_m,
                    o.shortest_m,
                    end_text(o),
                    name
                ));
            }
        }
        md.push_str("\nDecision memory at the end of each subtask:\n\n");
        for run in runs {
            for r in &run.per_policy[k].1 {
                md.push_str(&format!(
                    "- seed {} {} #{}: {}\n",
                    run.seed,
                    r.outcome.episode_id,
                    r.outcome.subtask_index,
                    r.notes.join("; ")
                ));
            }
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

    fn eval_json_with(seed_args: &[&str], threads: usize, dir: &Path, name: &str) -> String {
        let json = dir.join(format!("{name}.json"));
        let threads = threads.to_string();
        let mut argv = vec!["eval", "--episodes", "2", "--houses", "1"];
        argv.extend_from_slice(seed_args);
        argv.extend_from_slice(&[
            "--policy",
            "all",
            "--min-subtasks",
            "2",
            "--max-subtasks",
            "2",
            "--max-steps",
            "60",
            "--threads",
            &threads,
            "--json",
            json.to_str().expect("utf-8 path"),
        ]);
        let cli = Cli::parse_from(argv);
        run(cli.eval).expect("eval runs");
        std::fs::read_to_string(&json).expect("json written")
    }

    fn eval_json(threads: usize, dir: &Path) -> String {
        eval_json_with(&["--seed", "3"], threads, dir, &format!("threads{threads}"))
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("cgfm-eval-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        dir
    }

    /// Episodes run on worker threads, sharing one embedder and its cache, in any order: the
    /// summary must not depend on how many workers there were.
    #[test]
    fn one_and_two_workers_give_identical_json() {
        let dir = scratch("threads");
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
        // Every subtask is either explore or retrieve, and the graph was graded.
        for p in policies {
            let (e, r) = (p["explore"]["n"].as_u64(), p["retrieve"]["n"].as_u64());
            assert_eq!(e.zip(r).map(|(e, r)| e + r), Some(4), "{p}");
            assert!(
                p["graph_quality"]["nodes_per_object"].as_f64().is_some(),
                "{p}"
            );
        }
    }

    /// Two seeds: each seed's part is exactly the single-seed run, and the pooled
    /// statistics agree with the per-seed numbers.
    #[test]
    fn two_seeds_repeat_each_single_seed_run_and_pair_the_policies() {
        let dir = scratch("seeds");
        let single = eval_json_with(&["--seed", "4"], 1, &dir, "seed4");
        let both = eval_json_with(&["--seeds", "3-4"], 2, &dir, "seeds34");
        let _ = std::fs::remove_dir_all(&dir);
        let single: serde_json::Value = serde_json::from_str(&single).expect("json");
        let both: serde_json::Value = serde_json::from_str(&both).expect("json");
        assert_eq!(both["seeds"], serde_json::json!([3, 4]));
        assert_eq!(both["per_seed"].as_array().map(Vec::len), Some(2));
        assert_eq!(both["per_seed"][1], single, "seed 4 alone and within 3-4");
        let policies = both["policies"].as_array().expect("policies");
        assert_eq!(policies.len(), 3);
        let sr = |p: &serde_json::Value| p["overall"]["sr"]["mean"].as_f64().unwrap_or(f64::NAN);
        for (k, p) in policies.iter().enumerate() {
            assert_eq!(p["seeds"].as_u64(), Some(2), "{p}");
            assert_eq!(p["subtasks"].as_u64(), Some(8), "{p}");
            // The mean over seeds of the per-seed SRs.
            let per_seed: Vec<f64> = (0..2)
                .map(|s| {
                    both["per_seed"][s][k]["overall"]["sr"]
                        .as_f64()
                        .unwrap_or(f64::NAN)
                })
                .collect();
            assert!(
                (sr(p) - (per_seed[0] + per_seed[1]) / 2.0).abs() < 1e-9,
                "{p}"
            );
            let sd = p["overall"]["sr"]["sd"].as_f64().unwrap_or(f64::NAN);
            assert!((sd - (per_seed[0] - per_seed[1]).abs() / 2f64.sqrt()).abs() < 1e-9);
        }
        let paired = both["paired"].as_array().expect("paired");
        assert_eq!(paired.len(), 2);
        for (comparison, baseline) in paired.iter().zip(&policies[1..]) {
            assert_eq!(comparison["reference"], "cgfm");
            assert_eq!(comparison["baseline"], baseline["policy"]);
            let d = &comparison["overall"]["sr"];
            assert_eq!(d["n"].as_u64(), Some(8), "{comparison}");
            // Same subtask count in every seed: the paired mean is the difference of the
            // mean SRs.
            let diff = d["diff"].as_f64().unwrap_or(f64::NAN);
            assert!(
                (diff - (sr(&policies[0]) - sr(baseline))).abs() < 1e-9,
                "{comparison}"
            );
            let (lo, hi) = (
                d["lo"].as_f64().unwrap_or(f64::NAN),
                d["hi"].as_f64().unwrap_or(f64::NAN),
            );
            assert!(lo <= diff && diff <= hi, "{comparison}");
        }
    }

    #[test]
    fn seed_lists_ranges_and_conflicts() {
        assert_eq!(parse_seeds("1,2,3"), Ok(SeedList(vec![1, 2, 3])));
        assert_eq!(parse_seeds("1-5"), Ok(SeedList(vec![1, 2, 3, 4, 5])));
        assert_eq!(parse_seeds("1-3,7"), Ok(SeedList(vec![1, 2, 3, 7])));
        assert_eq!(parse_seeds(" 9 , 4-4 "), Ok(SeedList(vec![9, 4])));
        for bad in ["", "1,", "a", "3-1", "1-2,2", "1-x", "-1", "0-99999999"] {
            assert!(parse_seeds(bad).is_err(), "{bad}");
        }
        let parse = |argv: &[&str]| Cli::try_parse_from(argv).map(|c| c.eval.seeds());
        assert_eq!(parse(&["eval"]).ok(), Some(vec![1]));
        assert_eq!(parse(&["eval", "--seed", "7"]).ok(), Some(vec![7]));
        assert_eq!(
            parse(&["eval", "--seeds", "1-3,7"]).ok(),
            Some(vec![1, 2, 3, 7])
        );
        assert!(parse(&["eval", "--seed", "1", "--seeds", "2,3"]).is_err());
        let size = |argv: &[&str]| Cli::try_parse_from(argv).map(|c| c.eval.house_size);
        assert_eq!(size(&["eval"]).ok(), Some(HouseSize::Small));
        assert_eq!(
            size(&["eval", "--house-size", "large"]).ok(),
            Some(HouseSize::Large)
        );
        assert!(size(&["eval", "--house-size", "huge"]).is_err());
        let furniture = |argv: &[&str]| Cli::try_parse_from(argv).map(|c| c.eval.furniture);
        assert_eq!(furniture(&["eval"]).ok(), Some(FurnitureShapes::Boxes));
        assert_eq!(
            furniture(&["eval", "--furniture", "mesh"]).ok(),
            Some(FurnitureShapes::Meshes)
        );
        assert!(furniture(&["eval", "--furniture", "cubes"]).is_err());
    }
}
