//! `cgfm ctl`: talk to a running launcher (status, restart, stop, replace a stage).

use std::time::Duration;

use anyhow::{Context, bail};
use cgfm_launch::control::{Request, Response, StageStatus, request};
use cgfm_wire::status::Direction;

#[derive(clap::Args)]
pub struct Args {
    /// Domain of the launcher to talk to.
    #[arg(long, default_value = cgfm_bus::DEFAULT_DOMAIN)]
    domain: String,
    #[command(subcommand)]
    command: CtlCommand,
}

#[derive(clap::Subcommand)]
enum CtlCommand {
    /// Every stage: pid, state, restarts, uptime, time since its last heartbeat, input
    /// rate, messages in/out, last handle latency, rejected inputs (`--json`: all heartbeat
    /// fields, per-channel activity and gauges).
    Status {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Every channel the running stages read or write: delivery mode, publish rate,
    /// publishers and subscribers with their rates (from the heartbeats, like
    /// `dora topic hz`, without joining the domain as a reader).
    Topics {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Stop a stage's process and start it again.
    Restart { stage: String },
    /// Stop a stage and keep it down.
    Stop { stage: String },
    /// Swap a stage for another command without stopping the graph: the new process
    /// starts, takes over once it heartbeats, then the old one stops. If the new one
    /// fails, the old one keeps running.
    Replace {
        stage: String,
        /// The new command and its arguments (after `--`).
        #[arg(last = true, required = true, num_args = 1..)]
        command: Vec<String>,
    },
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let (message, timeout, json) = match args.command {
        CtlCommand::Topics { json } => return topics(&args.domain, json),
        CtlCommand::Status { json } => (Request::Status, Duration::from_secs(5), json),
        CtlCommand::Restart { stage } => {
            (Request::Restart { stage }, Duration::from_secs(5), false)
        }
        CtlCommand::Stop { stage } => (Request::Stop { stage }, Duration::from_secs(5), false),
        CtlCommand::Replace { stage, command } => {
            let Some((program, rest)) = command.split_first() else {
                bail!("replace needs a command after `--`");
            };
            // A relative path is meant from here, not from the launcher's folder.
            let program = if program.contains('/') {
                std::path::absolute(program)
                    .with_context(|| format!("resolving {program}"))?
                    .display()
                    .to_string()
            } else {
                program.clone()
            };
            let request = Request::Replace {
                stage,
                command: program,
                args: rest.to_vec(),
            };
            // The launcher answers once the new process is healthy or has failed.
            (request, Duration::from_secs(60), false)
        }
    };
    match request(&args.domain, &message, timeout)? {
        Response::Status { domain, stages } => {
            if json {
                let value = serde_json::json!({ "domain": domain, "stages": stages });
                println!("{}", serde_json::to_string_pretty(&value)?);
            } else {
                print_table(&domain, &stages);
            }
            Ok(())
        }
        Response::Done { message } => {
            println!("{message}");
            Ok(())
        }
        Response::Error { message } => bail!("{message}"),
    }
}

fn print_table(domain: &str, stages: &[StageStatus]) {
    println!("domain {domain}");
    println!(
        "{:<16} {:>8} {:<11} {:>8} {:>9} {:>6} {:>8} {:>9} {:>9} {:>8} {:>8}  last exit",
        "stage",
        "pid",
        "state",
        "restarts",
        "uptime_s",
        "hb_ms",
        "rate_hz",
        "in",
        "out",
        "lat_ms",
        "rejected"
    );
    for stage in stages {
        let or_dash = |v: Option<String>| v.unwrap_or_else(|| "-".into());
        let m = &stage.metrics;
        println!(
            "{:<16} {:>8} {:<11} {:>8} {:>9} {:>6} {:>8.1} {:>9} {:>9} {:>8} {:>8}  {}",
            stage.name,
            or_dash(stage.pid.map(|p| p.to_string())),
            stage.state,
            stage.restarts,
            or_dash(stage.uptime_s.map(|u| format!("{u:.1}"))),
            or_dash(stage.ms_since_heartbeat.map(|m| m.to_string())),
            m.rate_hz,
            m.counters.messages_in,
            m.counters.messages_out,
            or_dash(m.last_latency_ms.map(|l| format!("{l:.2}"))),
            m.counters.rejected_inputs,
            stage.last_exit.as_deref().unwrap_or("-"),
        );
    }
    // What needs attention, under the table.
    for stage in stages {
        if stage.metrics.gauge("checkpoint_failing") == Some(1.0) {
            println!(
                "{}: checkpointing is failing ({} failed writes; see its log)",
                stage.name,
                stage.metrics.gauge("checkpoint_failures").unwrap_or(0.0)
            );
        }
        if !stage.last_stderr.is_empty() {
            println!("{} ({}), its last stderr lines:", stage.name, stage.state);
            for line in &stage.last_stderr {
                println!("    {line}");
            }
        }
    }
}

/// One channel as `ctl topics` shows it, gathered from every stage's heartbeat.
#[derive(Debug, Default, serde::Serialize)]
struct Topic {
    channel: String,
    delivery: &'static str,
    /// Messages per second published, summed over the publishers (≈ 2 s window).
    rate_hz: f64,
    /// Messages published so far by the current publisher processes.
    messages: u64,
    publishers: Vec<Endpoint>,
    subscribers: Vec<Endpoint>,
}

#[derive(Debug, serde::Serialize)]
struct Endpoint {
    stage: String,
    messages: u64,
    rate_hz: f64,
}

/// Every channel some running stage reads or writes, by name.
fn topics_of(stages: &[StageStatus]) -> Vec<Topic> {
    let mut topics: std::collections::BTreeMap<String, Topic> = Default::default();
    for stage in stages.iter().filter(|s| s.pid.is_some()) {
        for activity in &stage.metrics.channels {
            let topic = topics
                .entry(activity.channel.clone())
                .or_insert_with(|| Topic {
                    channel: activity.channel.clone(),
                    ..Topic::default()
                });
            topic.delivery = if activity.lossless {
                "lossless"
            } else {
                "latest-only"
            };
            let endpoint = Endpoint {
                stage: stage.name.clone(),
                messages: activity.messages,
                rate_hz: activity.rate_hz,
            };
            match activity.direction {
                Direction::Out => {
                    topic.rate_hz += activity.rate_hz;
                    topic.messages += activity.messages;
                    topic.publishers.push(endpoint);
                }
                Direction::In => topic.subscribers.push(endpoint),
            }
        }
    }
    topics.into_values().collect()
}

fn topics(domain: &str, json: bool) -> anyhow::Result<()> {
    let Response::Status { domain, stages } =
        request(domain, &Request::Status, Duration::from_secs(5))?
    else {
        bail!("the launcher did not answer with a status");
    };
    let topics = topics_of(&stages);
    if json {
        let value = serde_json::json!({ "domain": domain, "topics": topics });
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(());
    }
    let endpoints = |list: &[Endpoint]| {
        if list.is_empty() {
            return "-".to_owned();
        }
        list.iter()
            .map(|e| format!("{} ({:.1} Hz)", e.stage, e.rate_hz))
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!("domain {domain} (rates over the stages' last ≈ 2 s)");
    println!(
        "{:<24} {:<12} {:>8} {:>9}  {:<28} subscribers",
        "channel", "delivery", "rate_hz", "messages", "publishers"
    );
    for topic in &topics {
        println!(
            "{:<24} {:<12} {:>8.1} {:>9}  {:<28} {}",
            topic.channel,
            topic.delivery,
            topic.rate_hz,
            topic.messages,
            endpoints(&topic.publishers),
            endpoints(&topic.subscribers),
        );
    }
    Ok(())
}
