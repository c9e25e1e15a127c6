//! The commands of the `nenv` program as a library: each subcommand's arguments and `run` in
//! [`cmd`], and the one output policy every command follows in [`output`]. The binary
//! (`src/main.rs`) parses the command line and calls them; the Python bindings
//! (`crates/nenv-py`) call the same functions, so a study driven from Python runs the code the
//! command line runs.

#![deny(unsafe_op_in_unsafe_fn)]

pub mod cmd;
pub mod output;
