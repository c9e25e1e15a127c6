//! Benchmarks and studies for nenv (see `benches/`).
