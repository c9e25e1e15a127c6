//! `nenv`: the command-line front end. Thin: parse, call a library, report.
//!
//! Each subcommand lives in its own module under `src/cmd/`; what every command does with its
//! outputs (names, checks before the work, `--force`, clean-up on errors and signals, standard
//! output) is the one policy of `src/output.rs`. Both are in the package's library (`src/lib.rs`),
//! which the Python bindings call too.

#![deny(unsafe_op_in_unsafe_fn)]

use anyhow::Result;
use clap::{Parser, Subcommand};
use nenv::{cmd, output};

#[derive(Parser)]
#[command(
    name = "nenv",
    version,
    about = "Importance sampling of HDR environment maps, neural and tabular",
    arg_required_else_help = true
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the conventions this build uses.
    Conventions,
    /// Describe a map: resolution, value range, energy, brightest direction, invalid values.
    Info(cmd::info::Args),
    /// Resample and rotate a map into the training data of the Python trainer.
    Prepare(cmd::prepare::Args),
    /// Draw importance samples of a map: .npy float32 [N, 4] rows (x, y, z, pdf_omega).
    Sample(cmd::sample::SampleArgs),
    /// Solid-angle density of a sampler at given directions or as an equirect picture.
    Pdf(cmd::pdf::PdfArgs),
    /// Train a NEnv model (flow + SIREN) for one map and export it as ONNX.
    Train(cmd::train::Args),
    /// Render a scene file (meshes lit by an environment map) to EXR and PNG.
    Render(cmd::render::RenderArgs),
    /// Measure every method on maps (and a scene): report.json, report.md, index.html, plots.
    Eval(cmd::eval::EvalArgs),
    /// Measure sample, pdf and radiance throughput on a map (M/s per thread).
    Bench(cmd::bench::BenchArgs),
}

fn main() {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        // `nenv` alone: the usage with the command list, on stderr, exit code 1.
        Err(e) if e.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            output::stderr_line(format_args!("{}", e.render().to_string().trim_end()));
            std::process::exit(1);
        }
        // Usage errors become one line and exit code 1.
        Err(e) if e.use_stderr() => {
            output::stderr_line(format_args!(
                "{}",
                output::one_line_usage_error(&e.to_string())
            ));
            std::process::exit(1);
        }
        // --help and --version: their text on standard output, which must take it (a closed
        // pipe exits quietly with 141, a full disk is a one-line error and exit code 1).
        Err(e) => {
            let text = e.render().to_string();
            let written = output::stdout_line(format_args!("{}", text.trim_end()))
                .and_then(|()| output::flush_stdout());
            match written {
                Ok(()) => std::process::exit(0),
                Err(e) => {
                    if let Some(code) = output::quiet_exit_code(&e) {
                        std::process::exit(code);
                    }
                    output::stderr_line(format_args!("error: {}", output::error_chain(&e)));
                    std::process::exit(1);
                }
            }
        }
    };
    install_panic_line();
    let result = output::install_signal_cleanup()
        .and_then(|()| run(cli))
        .and_then(|()| output::flush_stdout());
    // Outputs of a neural model that were NaN or infinite were replaced (density 0, black):
    // never silently.
    let bad = nenv_core::neural::nonfinite_outputs_total();
    if bad > 0 {
        output::stderr_line(format_args!(
            "warning: {bad} outputs of the neural model were NaN or infinite and were replaced \
             (density 0, black radiance); the model is broken where it was queried"
        ));
    }
    if let Err(e) = result {
        if let Some(code) = output::quiet_exit_code(&e) {
            std::process::exit(code);
        }
        output::stderr_line(format_args!("error: {}", output::error_chain(&e)));
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Conventions => cmd::conventions::run(),
        Command::Info(args) => cmd::info::run(args),
        Command::Prepare(args) => cmd::prepare::run(args),
        Command::Sample(args) => cmd::sample::run(&args),
        Command::Pdf(args) => cmd::pdf::run(&args),
        Command::Train(args) => cmd::train::run(args),
        Command::Render(args) => cmd::render::run(args),
        Command::Eval(args) => cmd::eval::run(args),
        Command::Bench(args) => cmd::bench::run(&args),
    }
}

/// A panic is a bug in nenv, never the user's input: it is reported as one line (the message and
/// where), exit code 101 as before; the backtrace follows only when `RUST_BACKTRACE` asks for it.
/// Unwinding still runs the clean-up of staged files and created folders.
fn install_panic_line() {
    std::panic::set_hook(Box::new(|info| {
        let msg = info
            .payload()
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| info.payload().downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".into());
        let at = info
            .location()
            .map(|l| format!(" at {}:{}", l.file(), l.line()))
            .unwrap_or_default();
        let msg = msg.replace('\n', " ");
        output::stderr_line(format_args!(
            "error: internal error (a bug in nenv, please report it): {msg}{at}"
        ));
        if std::env::var_os("RUST_BACKTRACE").is_some_and(|v| v != "0") {
            let bt = std::backtrace::Backtrace::force_capture();
            output::stderr_line(format_args!("{bt}"));
        }
    }));
}
