//! One module per subcommand.

pub mod conventions;
