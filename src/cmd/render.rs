//! `nenv render SCENE`: renders a scene file to a linear EXR and a tonemapped PNG.

use anyhow::Result;
use clap::Args;
use nenv_core::{RadianceKind, SamplerKind};
use nenv_render::scene::SceneDesc;
use nenv_render::{render, Scene, SceneOverrides, Strategy};
use std::path::PathBuf;

#[derive(Args)]
pub struct RenderArgs {
    /// The scene file (TOML).
    scene: PathBuf,
    /// Output path without extension: writes PREFIX.exr and PREFIX.png
    /// [default: out/<scene>_<sampler>_<radiance>].
    #[arg(long, short)]
    out: Option<PathBuf>,
    /// Override the scene's sampler.
    #[arg(long, value_enum)]
    sampler: Option<SamplerKind>,
    /// Override the scene's radiance.
    #[arg(long, value_enum)]
    radiance: Option<RadianceKind>,
    /// Override the scene's engine for a neural model: auto, ort (ONNX Runtime), native.
    #[arg(long, value_enum)]
    engine: Option<nenv_core::neural::Engine>,
    /// Override samples per pixel.
    #[arg(long)]
    spp: Option<u32>,
    /// Override the number of threads (0: every core).
    #[arg(long)]
    threads: Option<usize>,
    /// Override the seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Override the image width.
    #[arg(long)]
    width: Option<u32>,
    /// Override the image height.
    #[arg(long)]
    height: Option<u32>,
    /// Override the strategy: mis, light, bsdf.
    #[arg(long)]
    strategy: Option<Strategy>,
    /// Exposure of the PNG, in stops.
    #[arg(long, default_value_t = 0.0)]
    exposure: f32,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

pub fn run(args: RenderArgs) -> Result<()> {
    let desc = SceneDesc::read(&args.scene)?;
    let sampler = args.sampler.unwrap_or(desc.environment.sampler);
    let radiance = args.radiance.unwrap_or(desc.environment.radiance);
    let overrides = SceneOverrides {
        sampler: args.sampler,
        engine: args.engine,
        radiance: args.radiance,
        spp: args.spp,
        threads: args.threads,
        seed: args.seed,
        width: args.width,
        height: args.height,
        strategy: args.strategy,
    };
    let t0 = std::time::Instant::now();
    let mut scene = Scene::from_desc(desc, &args.scene, &overrides)?;
    let load_s = t0.elapsed().as_secs_f64();
    scene.settings.progress = !args.quiet;
    let prefix = args.out.unwrap_or_else(|| {
        let stem = args
            .scene
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "render".into());
        PathBuf::from("out").join(format!("{stem}_{}_{}", sampler.name(), radiance.name()))
    });
    let (image, stats) = render(&scene)?;
    let exr = prefix.with_extension("exr");
    let png = prefix.with_extension("png");
    image.write(&exr, &png, args.exposure)?;

    let e = &stats.env;
    println!(
        "rendered {}: {}x{}, {} spp, sampler {}, radiance {}, {} triangles, {} threads",
        args.scene.display(),
        image.width,
        image.height,
        scene.settings.spp,
        sampler.name(),
        radiance.name(),
        scene.geometry.triangle_count(),
        stats.threads
    );
    println!(
        "  scene set-up {:.2} s; render {:.2} s wall, {:.3} M samples/s, {:.2} M rays/s",
        load_s,
        stats.wall_s,
        stats.samples_per_s * 1e-6,
        stats.rays as f64 / stats.wall_s.max(1e-9) * 1e-6
    );
    println!(
        "  environment queries: {:.1}% of thread time ({:.2} of {:.2} s): sample {:.2} s ({} calls, {} dirs), pdf {:.2} s ({} calls, {} dirs), radiance {:.2} s ({} calls, {} dirs)",
        100.0 * stats.env_share,
        e.total_s(),
        stats.thread_s,
        e.sample_s,
        e.sample_calls,
        e.sample_dirs,
        e.pdf_s,
        e.pdf_calls,
        e.pdf_dirs,
        e.eval_s,
        e.eval_calls,
        e.eval_dirs
    );
    if stats.nonfinite > 0 {
        println!(
            "  warning: {} non-finite contributions dropped",
            stats.nonfinite
        );
    }
    println!("  wrote {} and {}", exr.display(), png.display());
    Ok(())
}
