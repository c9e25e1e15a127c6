//! Memory and build time of the tabular samplers (pc, hier, alias) per map: prints a Markdown table.
//!
//! `cargo run --release -p nenv-bench --bin memory`
//!
//! Maps: the shipped 1k map, its area-resampled versions at 4096x2048 and at 1025x513 (one pixel
//! above a power of two on each side: the worst case of the hierarchical sampler's padding), and
//! a 3x2 map. Build time is the fastest of 7 builds on one thread (wall clock).

#![deny(unsafe_op_in_unsafe_fn)]

use nenv_bench::{load_asset_map, BENCH_MAP};
use nenv_core::prepare::resample_area;
use nenv_core::tabular::{Alias2D, Hierarchical2D, PiecewiseConstant2D};
use nenv_core::EnvMap;
use std::time::Instant;

/// Fastest of 7 runs (the least disturbed by other work on a shared machine), in ms.
fn fastest_ms<T>(mut f: impl FnMut() -> T) -> (f64, T) {
    let mut times = Vec::new();
    let mut last = None;
    for _ in 0..7 {
        let t = Instant::now();
        last = Some(std::hint::black_box(f()));
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    (times[0], last.expect("ran at least once"))
}

fn human(bytes: f64) -> String {
    if bytes >= (1 << 20) as f64 {
        format!("{:.2} MiB", bytes / (1 << 20) as f64)
    } else {
        format!("{bytes:.0} B")
    }
}

fn row(label: &str, map: &EnvMap) {
    let px = (map.width() * map.height()) as f64;
    let (t_pc, pc) = fastest_ms(|| PiecewiseConstant2D::new(map));
    let (t_h, h) = fastest_ms(|| Hierarchical2D::new(map));
    let (t_a, a) = fastest_ms(|| Alias2D::new(map));
    let (m_pc, m_h, m_a) = (
        pc.memory_bytes() as f64,
        h.memory_bytes() as f64,
        a.memory_bytes() as f64,
    );
    println!(
        "| {label} | {}x{} | {} | {:.1} | {:.1} | {} | {:.1} | {:.1} | {} | {:.1} | {:.1} |",
        map.width(),
        map.height(),
        human(m_pc),
        m_pc / px,
        t_pc,
        human(m_h),
        m_h / px,
        t_h,
        human(m_a),
        m_a / px,
        t_a
    );
}

fn main() -> nenv_core::Result<()> {
    let map = load_asset_map(BENCH_MAP)?;
    println!(
        "| map | size | pc memory | pc B/px | pc build ms | hier memory | hier B/px | hier build ms \
         | alias memory | alias B/px | alias build ms |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    row("tiny", &resample_area(&map, 3, 2)?);
    row(BENCH_MAP, &map);
    row("worst padding", &resample_area(&map, 1025, 513)?);
    row("4k upsample", &resample_area(&map, 4096, 2048)?);
    Ok(())
}
