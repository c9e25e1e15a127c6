//! `nenv render SCENE`: renders a scene file to a linear EXR and a tonemapped PNG.

use crate::output::{ends_with_separator, with_appended_extension, Plan};
use anyhow::Result;
use clap::Args;
use nenv_core::io::{sha256_file, stage_exr, stage_png};
use nenv_core::neural::Manifest;
use nenv_core::{RadianceKind, SamplerKind};
use nenv_render::scene::SceneDesc;
use nenv_render::{render, Scene, SceneOverrides, Strategy};
use std::path::{Path, PathBuf};

/// The largest `--exposure`, in stops either way (2^64 scales any radiance past white or black).
const MAX_EXPOSURE: f32 = 64.0;

#[derive(Args)]
pub struct RenderArgs {
    /// The scene file (TOML).
    scene: PathBuf,
    /// Output: PREFIX writes PREFIX.exr and PREFIX.png (the name is kept whole, dots included;
    /// a final .exr or .png is dropped from it); a folder (ending in /) gets the default name
    /// [default: out/SCENE_SAMPLER_RADIANCE].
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
    /// Exposure of the PNG, in stops, -64..=64.
    #[arg(long, default_value_t = 0.0, value_parser = parse_exposure, allow_negative_numbers = true)]
    exposure: f32,
    /// Replace the EXR and PNG if they exist.
    #[arg(long)]
    force: bool,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

fn parse_exposure(s: &str) -> Result<f32, String> {
    match s.trim().parse::<f32>() {
        Ok(x) if x.is_finite() && x.abs() <= MAX_EXPOSURE => Ok(x),
        _ => Err(format!(
            "the exposure must be a number of stops in -{MAX_EXPOSURE}..={MAX_EXPOSURE}"
        )),
    }
}

/// The EXR and PNG paths: `out` as given (a final `.exr` or `.png` dropped), or the default name
/// in `out` when it names a folder, or in `out/` when there is no `out`.
fn output_paths(out: Option<&Path>, default_name: &str) -> (PathBuf, PathBuf) {
    let prefix = match out {
        None => PathBuf::from("out").join(default_name),
        Some(p) if ends_with_separator(p) || p.is_dir() => p.join(default_name),
        Some(p)
            if super::sample::has_extension(p, "exr") || super::sample::has_extension(p, "png") =>
        {
            p.with_extension("")
        }
        Some(p) => p.to_path_buf(),
    };
    (
        with_appended_extension(&prefix, "exr"),
        with_appended_extension(&prefix, "png"),
    )
}

/// The scene file's name without its final `.toml` (`studio.v2.toml` gives `studio.v2`).
fn scene_stem(scene: &Path) -> String {
    let name = scene
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "render".into());
    match name.len().checked_sub(5) {
        Some(i) if name.is_char_boundary(i) && name[i..].eq_ignore_ascii_case(".toml") && i > 0 => {
            name[..i].to_string()
        }
        _ => name,
    }
}

pub fn run(args: RenderArgs) -> Result<()> {
    let desc = SceneDesc::read(&args.scene)?;
    let sampler = args.sampler.unwrap_or(desc.environment.sampler);
    let radiance = args.radiance.unwrap_or(desc.environment.radiance);

    // The outputs, checked before the (long) work.
    let base = args.scene.parent().unwrap_or(Path::new(""));
    let map = desc.environment.map.as_ref().map(|m| base.join(m));
    let model = desc.environment.model.as_ref().map(|m| base.join(m));
    let mut plan = Plan::new(args.force);
    plan.input(&args.scene);
    for p in map.iter().chain(&model) {
        plan.input(p);
    }
    for mesh in desc.objects.iter().filter_map(|o| o.mesh.as_ref()) {
        plan.input(&base.join(mesh));
    }
    let default_name = format!(
        "{}_{}_{}",
        scene_stem(&args.scene),
        sampler.name(),
        radiance.name()
    );
    let (exr, png) = output_paths(args.out.as_deref(), &default_name);
    plan.file(&exr)?;
    plan.file(&png)?;
    if sampler == SamplerKind::Neural {
        if let (Some(map), Some(model)) = (&map, &model) {
            warn_if_model_of_another_map(map, model);
        }
    }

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
    for w in scene.environment.warnings() {
        crate::warn!("{w}");
    }
    let load_s = t0.elapsed().as_secs_f64();
    scene.settings.progress = !args.quiet;
    let (image, stats) = render(&scene)?;
    if let Some(bad) = image.non_finite() {
        anyhow::bail!(
            "{}: {bad}: the radiance overflows f32 (lower the map's values or environment.scale); nothing written",
            args.scene.display()
        );
    }
    let (w, h) = (image.width as usize, image.height as usize);
    let staged = vec![
        stage_exr(&exr, w, h, &image.pixels)?,
        stage_png(&png, w, h, &image.pixels, args.exposure)?,
    ];
    plan.commit(staged)?;
    let written = format!("{} and {}", exr.display(), png.display());
    crate::output::report_written(&written, || {
        let e = &stats.env;
        crate::say!(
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
        crate::say!(
            "  scene set-up {:.2} s; render {:.2} s wall, {:.3} M samples/s, {:.2} M rays/s",
            load_s,
            stats.wall_s,
            stats.samples_per_s * 1e-6,
            stats.rays as f64 / stats.wall_s.max(1e-9) * 1e-6
        );
        crate::say!(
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
            crate::warn!(
                "{}: {} non-finite contributions dropped",
                args.scene.display(),
                stats.nonfinite
            );
        }
        crate::say!("  wrote {written}");
        Ok(())
    })
}

/// Warns when the scene's model was trained on another file than the scene's map (the model then
/// samples a density that does not follow the radiance: correct, but with more noise).
fn warn_if_model_of_another_map(map: &Path, model: &Path) {
    let Ok(manifest) = Manifest::read(&model.join("nenv.json")) else {
        return; // The scene build reports a model that does not load.
    };
    let Ok(have) = sha256_file(map) else {
        return;
    };
    let want = &manifest.source.sha256;
    if !want.eq_ignore_ascii_case(&have) {
        crate::warn!(
            "{}: the model in {} was trained on another file (sha256 {want}, this map {have}); the neural sampler will not follow this map",
            map.display(),
            model.display()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_names_are_kept_whole() {
        let p = |s: &str| PathBuf::from(s);
        assert_eq!(
            output_paths(Some(&p("out/run.1")), "d"),
            (p("out/run.1.exr"), p("out/run.1.png"))
        );
        assert_eq!(
            output_paths(Some(&p("a/r.EXR")), "d"),
            (p("a/r.exr"), p("a/r.png"))
        );
        assert_eq!(
            output_paths(Some(&p("no-such-folder/")), "d"),
            (p("no-such-folder/d.exr"), p("no-such-folder/d.png"))
        );
        assert_eq!(output_paths(None, "d"), (p("out/d.exr"), p("out/d.png")));
        assert_eq!(scene_stem(&p("s/studio.v2.toml")), "studio.v2");
        assert_eq!(scene_stem(&p("scene")), "scene");
        assert_eq!(scene_stem(&p(".toml")), ".toml");
    }

    #[test]
    fn exposure_is_bounded() {
        assert_eq!(parse_exposure("-2.5"), Ok(-2.5));
        for bad in ["nan", "inf", "65", "-1e9", "x"] {
            assert!(
                parse_exposure(bad).unwrap_err().contains("-64..=64"),
                "{bad}"
            );
        }
    }
}
