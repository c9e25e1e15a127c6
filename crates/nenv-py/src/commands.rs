//! `nenv.train` and `nenv.evaluate`: the code of `nenv train` and `nenv eval`
//! (`nenv::cmd::train::run`, `nenv::cmd::eval::run_report`), output policy included.
//!
//! The Python wrappers (`python/nenv/_commands.py`) turn keyword arguments into the commands'
//! flags; the flags are parsed here by the commands' own clap definitions, so the defaults,
//! ranges and messages are the command line's.

use crate::errors;
use clap::Parser;
use pyo3::prelude::*;

#[derive(Parser)]
#[command(name = "nenv train", no_binary_name = true)]
struct Train {
    #[command(flatten)]
    args: nenv::cmd::train::Args,
}

#[derive(Parser)]
#[command(name = "nenv eval", no_binary_name = true)]
struct Eval {
    #[command(flatten)]
    args: nenv::cmd::eval::EvalArgs,
}

/// Parses `argv` (without the program name) as the command `C`'s arguments.
fn parse<C: Parser>(py: Python<'_>, argv: Vec<String>) -> PyResult<C> {
    C::try_parse_from(argv)
        .map_err(|e| errors::argument(py, nenv::output::one_line_usage_error(&e.to_string())))
}

/// Runs `nenv train ARGV...` (the lock released; the trainer's progress goes to stderr).
#[pyfunction]
pub fn _train(py: Python<'_>, argv: Vec<String>) -> PyResult<()> {
    let cli: Train = parse(py, argv)?;
    py.detach(|| nenv::cmd::train::run(cli.args))
        .map_err(|e| errors::command(py, &e))
}

/// Runs `nenv eval ARGV...` and returns the report as JSON (report.json's text).
#[pyfunction]
pub fn _evaluate(py: Python<'_>, argv: Vec<String>) -> PyResult<String> {
    let cli: Eval = parse(py, argv)?;
    let report = py
        .detach(|| nenv::cmd::eval::run_report(cli.args))
        .map_err(|e| errors::command(py, &e))?;
    Ok(report.to_json())
}
