//! Times renders of a scene file, interleaving variants and keeping the best of each (the
//! machine may be shared: wall time and process CPU time are both printed).
//!
//! `cargo run --release -p nenv-render --example render_timing -- SCENE SPP THREADS REPEATS [WAVE...]`

use nenv_render::{render, Scene, SceneOverrides};
use std::path::PathBuf;

/// User + system CPU seconds of this process so far (Linux `/proc/self/stat`).
fn cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = after
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|x| x.parse().ok())
        .collect();
    f.iter().sum::<f64>() / 100.0
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 4 {
        return Err("usage: render_timing SCENE SPP THREADS REPEATS [WAVE...]".into());
    }
    let scene = PathBuf::from(&args[0]);
    let ov = SceneOverrides {
        spp: Some(args[1].parse()?),
        threads: Some(args[2].parse()?),
        ..Default::default()
    };
    let repeats: usize = args[3].parse()?;
    let waves: Vec<usize> = if args.len() > 4 {
        args[4..]
            .iter()
            .map(|w| w.parse())
            .collect::<Result<_, _>>()?
    } else {
        vec![nenv_render::RenderSettings::default().max_wave]
    };
    let mut s = Scene::load(&scene, &ov)?;
    let mut best = vec![(f64::INFINITY, f64::INFINITY, [0.0f64; 3]); waves.len()];
    for _ in 0..repeats {
        for (k, &w) in waves.iter().enumerate() {
            s.settings.max_wave = w;
            let c0 = cpu_s();
            let (img, st) = render(&s)?;
            let c = cpu_s() - c0;
            let b = &mut best[k];
            b.0 = b.0.min(st.wall_s);
            b.1 = b.1.min(c);
            b.2 = img.mean();
        }
    }
    println!("| max_wave | best wall s | best CPU s | mean |");
    println!("|---:|---:|---:|---|");
    for (w, (wall, cpu, m)) in waves.iter().zip(&best) {
        println!(
            "| {w} | {wall:.3} | {cpu:.3} | {:.5} {:.5} {:.5} |",
            m[0], m[1], m[2]
        );
    }
    Ok(())
}
