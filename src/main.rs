//! The `quadpilot` command line (DESIGN §5). Exit codes: 0 success, 1 the flight failed,
//! 2 bad input.

use clap::{Args, Parser, Subcommand};
use quadpilot::cli;
use std::path::PathBuf;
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
    Fly(cli::FlyArgs),
    /// Plan only: path length, waypoints and timings.
    Plan(PlanArgs),
    /// Run the CrazyFlie SITL alone as a MAVLink vehicle.
    Sitl(cli::SitlArgs),
    /// Step-response test on the SITL (the seed's Lab 1): rise, settling, overshoot, delay.
    Step(quadpilot::step::StepArgs),
    /// Fly many missions (× seeds) in parallel and tabulate the results.
    Batch(quadpilot::batch::BatchArgs),
    /// Serve a mission to ground control stations (the vehicle waits landed for a GCS).
    Serve(quadpilot::serve::ServeArgs),
    /// Upload a mission file (mission JSON, QGC .plan or WPL) to a vehicle over MAVLink.
    Upload(quadpilot::upload::UploadArgs),
    /// Write a mission as a QGroundControl .plan and/or a QGC WPL 110 file.
    Export(quadpilot::upload::ExportArgs),
}

#[derive(Args, Debug)]
struct PlanArgs {
    mission: PathBuf,
    /// Print one JSON object instead of a summary.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    common: cli::CommonArgs,
}

fn main() -> ExitCode {
    let args = Cli::parse();
    cli::init_logging(args.verbose, args.quiet);
    let result = match args.command {
        Command::Fly(a) => cli::fly(&a),
        Command::Plan(a) => cli::plan(&a.mission, &a.common, a.json),
        Command::Sitl(a) => cli::sitl(&a),
        Command::Step(a) => quadpilot::step::run(&a, args.quiet),
        Command::Batch(a) => quadpilot::batch::run(&a, args.quiet),
        Command::Serve(a) => quadpilot::serve::serve(&a),
        Command::Upload(a) => quadpilot::upload::upload(&a),
        Command::Export(a) => quadpilot::upload::export(&a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(e.exit_code())
        }
    }
}
