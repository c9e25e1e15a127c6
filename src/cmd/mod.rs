//! One module per subcommand.

pub mod conventions;
pub mod pdf;
pub mod sample;
pub mod sampler;
