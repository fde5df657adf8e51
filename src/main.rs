//! `grindvis` command line: the service (`serve`), calls to it (`client`, `health`) and the
//! offline jobs on files (detect, register, calibrate, transform, fit-sphere, demo). Each
//! command lives in `cli/`; this file only parses and dispatches.

mod cli;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "grindvis", version, about = "3D vision for a robotic grinding cell")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the gRPC service (VisionService, health, reflection, /metrics). With no settings at
    /// all it listens on 127.0.0.1:50051 with data in ./grindvis-data. Settings come from
    /// --config FILE (TOML), then GRINDVIS_* variables, then these flags.
    Serve(cli::serve::ServeArgs),
    /// Call a running service with the same JSON files the offline commands use.
    Client {
        #[command(flatten)]
        conn: cli::client::Connection,
        #[command(subcommand)]
        cmd: cli::client::ClientCommand,
    },
    /// Ask a running service's health service; exit 0 when SERVING, 1 otherwise.
    Health {
        #[command(flatten)]
        conn: cli::client::Connection,
        /// Service name to ask for ("" = the whole server).
        #[arg(long, default_value = "")]
        service: String,
    },
    /// Run Detect on a built-in synthetic workpiece (no files needed) and print the targets.
    Demo(cli::demo::DemoArgs),
    /// Find the extra material on a scan and its grinding path; prints the DetectResponse as
    /// proto3 JSON. Exit code 0 on success, 2 for bad input, 3 when the registration is not
    /// trustworthy (nothing is produced from it).
    Detect(cli::detect::DetectArgs),
    /// Calibrate the scanner against the robot from sphere observations: reads a
    /// CalibrateRequest (proto3 JSON), writes a CalibrateResponse.
    Calibrate(cli::calib::CalibrateArgs),
    /// Transform scanner-frame points and normals into the robot base frame: reads a
    /// TransformRequest and a Calibration (or CalibrateResponse), writes a TransformResponse.
    Transform(cli::calib::TransformArgs),
    /// Fit the target sphere in a cloud (PLY/PCD/XYZ, scanner frame) and print its center.
    FitSphere(cli::calib::FitSphereArgs),
    /// Register a sample cloud to a scan and print the registration as JSON.
    Register(cli::register::RegisterArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("grindvis: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Serve(args) => cli::serve::serve(args),
        Command::Client { conn, cmd } => cli::client::run(&conn, cmd),
        Command::Health { conn, service } => cli::client::health(&conn, &service),
        Command::Demo(args) => cli::demo::run(args),
        Command::Detect(args) => cli::detect::run(args),
        Command::Calibrate(args) => cli::calib::calibrate_cmd(args),
        Command::Transform(args) => cli::calib::transform_cmd(args),
        Command::FitSphere(args) => cli::calib::fit_sphere_cmd(args),
        Command::Register(args) => cli::register::run(args),
    }
}
