//! `nenv`: the command-line front end. Thin: parse, call a library, report.
//!
//! Each subcommand lives in its own module under `src/cmd/`.

use anyhow::Result;
use clap::{Parser, Subcommand};

mod cmd;

#[derive(Parser)]
#[command(
    name = "nenv",
    version,
    about = "Importance sampling of HDR environment maps, neural and tabular"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the conventions this build uses.
    Conventions,
    /// Render a scene file (meshes lit by an environment map) to EXR and PNG.
    Render(cmd::render::RenderArgs),
}

fn main() {
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Conventions => cmd::conventions::run(),
        Command::Render(args) => cmd::render::run(args),
    }
}
