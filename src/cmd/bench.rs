//! `nenv bench MAP [--threads N] [--batch B] [--n N] [--round-s S] [--json]`: how fast the
//! exact samplers and the radiance lookup run on a map, on this machine.
//!
//! Prints, per thread, million elements per second of `sample` (directions with densities) and
//! `pdf` for each tabular sampler, and of the radiance lookup (bilinear and nearest), at `B`
//! elements per call (625 = a 25x25 tile, the renderer's batch). `N` threads run at once, each
//! working through its share of the `N` elements per pass. The rule is the one meter of
//! `nenv_core::timing` (the same as `nenv eval`'s rates): each thread's CPU time (less distorted
//! by other work on the machine), best of 5 rounds of at least `S` seconds each (0.06 by
//! default) after a warm-up pass, with the wall-clock figure beside it; both outputs state it.
//! For per-thread figures on a busy machine, pin the process: `taskset -c 0 nenv bench MAP`.

use anyhow::Result;
use clap::Args;
use nenv_core::timing::Meter;
use nenv_core::SamplerKind;
use nenv_eval::speed::{tabular_figures, FiguresConfig};
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Environment map (.hdr or .exr).
    pub map: PathBuf,
    /// Threads working at once.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
    pub threads: u64,
    /// Elements per call.
    #[arg(long, default_value_t = 625, value_parser = clap::value_parser!(u64).range(1..=(1 << 20)))]
    pub batch: u64,
    /// Elements per pass, over all threads.
    #[arg(long, default_value_t = 1_000_000, value_parser = clap::value_parser!(u64).range(1..=(1 << 28)))]
    pub n: u64,
    /// Seconds of thread CPU time each of the 5 timed rounds lasts at the least (at least one
    /// pass a round).
    #[arg(long, value_name = "S", default_value_t = Meter::DEFAULT_ROUND_S)]
    pub round_s: f64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &BenchArgs) -> Result<()> {
    if !(args.round_s.is_finite() && (0.0..=60.0).contains(&args.round_s)) {
        anyhow::bail!(
            "--round-s must be between 0 and 60 seconds (got {})",
            args.round_s
        );
    }
    let map = Arc::new(super::load_map_for_cli(&args.map, false)?.map);
    let cfg = FiguresConfig {
        samplers: SamplerKind::TABULAR.to_vec(),
        threads: args.threads as usize,
        batch: args.batch as usize,
        n: args.n as usize,
        meter: Meter {
            min_round_s: args.round_s,
        },
        ..FiguresConfig::default()
    };
    let rule = cfg.meter.rule();
    if !args.json {
        crate::note!(
            "measuring {} ({}x{}): {} threads, batch {}, {} elements per pass; {rule}",
            args.map.display(),
            map.width(),
            map.height(),
            cfg.threads,
            cfg.batch,
            cfg.n,
        );
    }
    let figures = tabular_figures(map.clone(), &cfg)?;
    if args.json {
        let mut ops = serde_json::Map::new();
        let mut walls = serde_json::Map::new();
        for f in &figures {
            let entry = ops
                .entry(f.op)
                .or_insert_with(|| serde_json::Value::Object(Default::default()));
            entry[f.method.as_str()] = serde_json::json!(f.mega_per_s_per_thread);
            let wall = walls
                .entry(f.op)
                .or_insert_with(|| serde_json::Value::Object(Default::default()));
            wall[f.method.as_str()] = serde_json::json!(f.mega_per_wall_s_per_thread);
        }
        let out = serde_json::json!({
            "map": args.map.display().to_string(),
            "width": map.width(),
            "height": map.height(),
            "threads": cfg.threads,
            "batch": cfg.batch,
            "n": cfg.n,
            "unit": "M elements per second of thread CPU time, per thread",
            "rule": rule,
            "figures": ops,
            "wall_clock": walls,
        });
        crate::say!("{out}");
    } else {
        crate::say!("| op | method | M/s per thread (CPU time) | M/s per thread (wall clock) |");
        crate::say!("|---|---|---:|---:|");
        for f in &figures {
            crate::say!(
                "| {} | {} | {:.1} | {:.1} |",
                f.op,
                f.method,
                f.mega_per_s_per_thread,
                f.mega_per_wall_s_per_thread
            );
        }
        crate::say!("\nM elements per second per thread: {rule}.");
    }
    Ok(())
}
