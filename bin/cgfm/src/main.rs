//! `cgfm`: one command-line tool for the whole stack. Each subcommand lives in its own
//! module; this file only parses and dispatches.

mod bench_bridge;
mod bench_bus;
mod bench_core;
mod bench_perception;
mod bench_pipeline;
mod bench_render;
mod ctl;
mod demo;
mod drill;
mod episode_args;
mod episodes;
mod eval;
mod glance_picture;
mod goal;
mod launch;
mod map;
mod record;
mod replay;
mod robot_eval;
mod scene;
mod soak;
mod view;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "cgfm",
    version,
    about = "CGFM-Nav: object-goal navigation stack"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the whole stack as a process graph on the simulator for one episode; write the report.
    Demo(demo::Args),
    /// Start every stage of a graph file as its own process and supervise it.
    Launch(launch::Args),
    /// Record channels of a running graph into an MCAP file (raw and viewer channels).
    Record(record::Args),
    /// A live Foxglove WebSocket server with the viewer channels of a running graph.
    View(view::Args),
    /// Publish a recording's goal, detection, odometry and frame channels again.
    Replay(replay::Args),
    /// Talk to a running launcher: status, restart, stop, replace a stage.
    Ctl(ctl::Args),
    /// Send an operator goal to a running robot graph, or cancel one; `--wait` follows it.
    Goal(goal::Args),
    /// Fault drill: kill -9 random stages during an episode; respawn times, node counts, stale resources.
    Drill(drill::Args),
    /// Inspect ROS map_server maps (PGM + YAML): areas, frontiers, paths.
    Map(map::Args),
    /// Generate, render and import simulator scenes.
    Scene(scene::Args),
    /// Generate GOAT-style lifelong episodes.
    Episodes(episodes::Args),
    /// Run the demo graph for a long time, episodes back to back; RSS and CPU per stage, plot.
    Soak(soak::Args),
    /// Run lifelong episodes in-process on the simulator and print SR/SPL per policy.
    Eval(eval::Args),
    /// SR/SPL with continuous motion: the robot graph on the robot-like simulator, per policy.
    RobotEval(robot_eval::Args),
    /// Benchmarks with a baseline in the same run.
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Field, geodesics, frontiers, A* and map update on a synthetic 30 m house.
    Core(bench_core::Args),
    /// Renderer frames per second on a procedural house.
    Render(bench_render::Args),
    /// Median ms per frame of each configured ONNX model and of the whole perception chain.
    Perception(bench_perception::Args),
    /// One-way latency of the bus (iceoryx2) and of a Unix socket, per payload size.
    Bus(bench_bus::Args),
    /// RGB-D frames and graph deltas across a Zenoh link on loopback (two `cgfm-bridge`
    /// processes) next to iceoryx2, in the same run.
    Bridge(bench_bridge::Args),
    /// The launched graph free-running on the simulator: end-to-end latency per stage,
    /// skipped inputs, CPU and RSS, optionally under a CPU hog.
    Pipeline(bench_pipeline::Args),
    /// A subscriber process of `bench bus` (started by it).
    #[command(hide = true)]
    BusWorker(bench_bus::WorkerArgs),
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("CGFM_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => demo::run(args),
        Command::Launch(args) => launch::run(args),
        Command::Record(args) => record::run(args),
        Command::Replay(args) => replay::run(args),
        Command::View(args) => view::run(args),
        Command::Ctl(args) => ctl::run(args),
        Command::Goal(args) => goal::run(args),
        Command::Drill(args) => drill::run(args),
        Command::Map(args) => map::run(args),
        Command::Scene(args) => scene::run(args),
        Command::Episodes(args) => episodes::run(args),
        Command::Eval(args) => eval::run(args),
        Command::RobotEval(args) => robot_eval::run(args),
        Command::Soak(args) => soak::run(args),
        Command::Bench(BenchCommand::Core(args)) => bench_core::run(args),
        Command::Bench(BenchCommand::Render(args)) => bench_render::run(args),
        Command::Bench(BenchCommand::Perception(args)) => bench_perception::run(args),
        Command::Bench(BenchCommand::Bus(args)) => bench_bus::run(args),
        Command::Bench(BenchCommand::Bridge(args)) => bench_bridge::run(args),
        Command::Bench(BenchCommand::Pipeline(args)) => bench_pipeline::run(args),
        Command::Bench(BenchCommand::BusWorker(args)) => bench_bus::run_worker(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
