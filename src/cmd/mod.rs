//! One module per subcommand.

pub mod conventions;
pub mod render;
