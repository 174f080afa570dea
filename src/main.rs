//! The `quadpilot` command line (DESIGN §5): the clap tree, dispatching to [`quadpilot::app`].
//! Exit codes: 0 success, 1 the flight failed, 2 bad input.

use clap::{Parser, Subcommand};
use quadpilot::app;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "quadpilot",
    version,
    about = "MAVLink quadrotor autopilot with a CrazyFlie SITL"
)]
struct Cli {
    /// More log output (-v, -vv).
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// Only errors.
    #[arg(short, long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Plan and fly a mission on the SITL (over MAVLink UDP on loopback by default).
    Fly(app::fly::FlyCommand),
    /// Plan only: path length, waypoints and timings.
    Plan(app::plan::PlanArgs),
    /// Run the CrazyFlie SITL alone as a MAVLink vehicle.
    Sitl(app::SitlArgs),
    /// Step-response test on the SITL (the seed's Lab 1): rise, settling, overshoot, delay.
    Step(app::step::StepArgs),
    /// Fly many missions (× seeds) in parallel and tabulate the results.
    Batch(app::batch::BatchArgs),
    /// Fly every controller over the same cases (steps, figure-8, profiles, mismatch sweeps).
    Compare(app::compare::CompareArgs),
    /// Combine the shards of a `batch` or `compare --shard I/N` campaign into the tables an unsharded run writes.
    Merge(app::shard::MergeArgs),
    /// Speed–accuracy frontier: fly a mission from the lab to the race profile, both objectives.
    Frontier(app::frontier::FrontierArgs),
    /// Fit the vehicle (mass, motor lag, latency, drag) to a flight log; write a vehicle file.
    Identify(app::identify::IdentifyArgs),
    /// Serve a mission to ground control stations (the vehicle waits landed for a GCS).
    Serve(app::serve::ServeArgs),
    /// Upload a mission file (mission JSON, QGC .plan or WPL) to a vehicle over MAVLink.
    Upload(app::upload::UploadArgs),
    /// Write a mission as a QGroundControl .plan and/or a QGC WPL 110 file.
    Export(app::upload::ExportArgs),
}

fn main() -> ExitCode {
    let args = Cli::parse();
    app::init_logging(args.verbose, args.quiet);
    let result = match args.command {
        Command::Fly(a) => app::fly::fly_command(&a),
        Command::Plan(a) => app::plan::plan(&a),
        Command::Sitl(a) => app::sitl::sitl(&a),
        Command::Step(a) => app::step::run(&a, args.quiet),
        Command::Batch(a) => app::batch::run(&a, args.quiet),
        Command::Compare(a) => app::compare::run(&a, args.quiet),
        Command::Merge(a) => app::shard::merge(&a),
        Command::Frontier(a) => app::frontier::run(&a, args.quiet),
        Command::Identify(a) => app::identify::run(&a),
        Command::Serve(a) => app::serve::serve(&a),
        Command::Upload(a) => app::upload::upload(&a),
        Command::Export(a) => app::upload::export(&a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(e.exit_code())
        }
    }
}
