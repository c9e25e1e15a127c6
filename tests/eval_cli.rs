//! End-to-end tests of `nenv eval`: a tiny map (the shipped 1k sky area-resampled to 64x32), a
//! broken map beside it, the shipped tiny model and a tiny scene. One run, shared by the tests:
//! it must write every file, report the broken map in its table and still evaluate the other,
//! and produce a page that a browser (headless Chromium) opens with every picture decoded.

use base64::Engine as _;
use std::path::PathBuf;
use std::process::Command;
use std::sync::OnceLock;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

const SCENE: &str = r#"
[camera]
origin = [0.0, 0.8, 3.2]
target = [0.0, 0.4, 0.0]
fov = 40
width = 48
height = 32

[[objects]]
mesh = "spot.obj"
translate = [0.0, 0.73, 0.0]
material = { type = "conductor", f0 = [0.95, 0.64, 0.54], alpha = 0.2 }

[[objects]]
shape = "quad"
size = [6.0, 6.0]
material = { type = "diffuse", albedo = [0.5, 0.5, 0.5] }

[environment]
map = "replaced-by-nenv-eval.hdr"
scale = 0.5

[integrator]
spp = 4
seed = 3
"#;

const METHODS: [&str; 7] = [
    "pc",
    "hier",
    "neural",
    "neural/image",
    "pc/neural",
    "sh:4",
    "sg:8",
];

/// The tiny map (the shipped sky area-resampled to 64x32), the tiny scene and its mesh, in `d`.
fn setup(d: &std::path::Path) {
    let loaded = nenv_core::io::load_map(
        &repo().join("assets/envmaps/noon_grass_1k.hdr"),
        &Default::default(),
    )
    .unwrap();
    let small = nenv_core::prepare::resample_area(&loaded.map, 64, 32).unwrap();
    nenv_core::io::write_exr(&d.join("tiny.exr"), 64, 32, small.pixels()).unwrap();
    std::fs::copy(
        repo().join("assets/meshes/spot_low_resolution.obj"),
        d.join("spot.obj"),
    )
    .unwrap();
    std::fs::write(d.join("scene.toml"), SCENE).unwrap();
}

struct Run {
    _dir: tempfile::TempDir,
    out: PathBuf,
    stdout: String,
    stderr: String,
    ok: bool,
}

/// The one evaluation every test looks at.
fn run() -> &'static Run {
    static RUN: OnceLock<Run> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        setup(d);
        std::fs::write(
            d.join("bad.hdr"),
            b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 8 +X",
        )
        .unwrap();
        let out = d.join("report");
        let model = repo().join("assets/models/noon_grass_1k-tiny");
        let output = Command::new(env!("CARGO_BIN_EXE_nenv"))
            .args([
                "eval",
                "tiny.exr",
                "bad.hdr",
                "--scene",
                "scene.toml",
                "--model",
            ])
            .arg(&model)
            .args(["--methods", &METHODS.join(",")])
            .args([
                "--spp",
                "4",
                "--reference-spp",
                "32",
                "--recon-size",
                "64x32",
            ])
            .args([
                "--speed-time-s",
                "0.02",
                "--scales",
                "64,128",
                "--threads",
                "2",
            ])
            .args(["--out", "report", "-q"])
            .current_dir(d)
            .output()
            .expect("nenv runs");
        Run {
            out,
            stdout: String::from_utf8_lossy(&output.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&output.stderr).into_owned(),
            // bad.hdr fails its rows: the report is written all the same and the exit status
            // says it is incomplete (1, with one error line naming the failures).
            ok: output.status.code() == Some(1)
                && String::from_utf8_lossy(&output.stderr)
                    .lines()
                    .last()
                    .is_some_and(|l| l.starts_with("error: ") && l.contains("rows failed")),
            _dir: dir,
        }
    })
}

fn report() -> serde_json::Value {
    let r = run();
    assert!(r.ok, "nenv eval failed:\n{}\n{}", r.stdout, r.stderr);
    let text = std::fs::read_to_string(r.out.join("report.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn rows<'a>(j: &'a serde_json::Value, map: &str) -> Vec<&'a serde_json::Value> {
    j["rows"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["map"] == map)
        .collect()
}

#[test]
fn eval_writes_every_file_and_every_measure() {
    let r = run();
    let j = report();
    for f in ["report.json", "report.md", "index.html"] {
        assert!(r.out.join(f).is_file(), "{f} missing");
    }
    let plots: Vec<PathBuf> = std::fs::read_dir(r.out.join("plots"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(plots.len(), 3, "{plots:?}");
    for p in &plots {
        let img = image::open(p).unwrap();
        assert!(img.width() > 100 && img.height() > 100);
    }
    let tiny = rows(&j, "tiny.exr");
    assert_eq!(tiny.len(), METHODS.len());
    for (row, m) in tiny.iter().zip(
        // pc first (its render time sets the equal-time budget), the rest in the given order.
        [
            "pc",
            "hier",
            "neural",
            "neural/image",
            "pc/neural",
            "sh:4",
            "sg:8",
        ],
    ) {
        assert_eq!(row["method"], m);
        assert!(row["error"].is_null(), "{m}: {}", row["error"]);
        for key in [
            "memory_bytes",
            "build_s",
            "sample_mps",
            "pdf_mps",
            "radiance_mps",
            "kl",
            "chi2",
            "render_relmse_equal_spp",
            "render_bias_equal_spp",
            "render_relmse_equal_time",
            "efficiency",
        ] {
            let v = row[key].as_f64().unwrap_or(-1.0);
            assert!(v >= 0.0 && v.is_finite(), "{m}: {key} = {}", row[key]);
        }
        let has_recon = row["radiance"] != "image";
        for key in ["psnr_db", "ssim", "flip"] {
            assert_eq!(row[key].is_number(), has_recon, "{m}: {key} = {}", row[key]);
        }
    }
    // The exact samplers reproduce the map's distribution; the tiny model does not.
    assert!(tiny[0]["kl"].as_f64().unwrap() < 1e-5);
    assert!(tiny[1]["kl"].as_f64().unwrap() < 1e-5);
    assert!(tiny[2]["kl"].as_f64().unwrap() > 1e-3);
    // SH and SG are compact; the flow's memory is its graphs.
    assert!(tiny[2]["memory_bytes"].as_u64().unwrap() < 1 << 20);
    // With a scene there is a recommendation, and the scale study covers both sizes.
    assert_eq!(j["recommendations"].as_array().unwrap().len(), 1);
    let widths: Vec<u64> = j["scale"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["width"].as_u64().unwrap())
        .collect();
    assert!(widths.contains(&64) && widths.contains(&128), "{widths:?}");
    let md = std::fs::read_to_string(r.out.join("report.md")).unwrap();
    for part in [
        "## tiny.exr",
        "Table 1",
        "Table 2",
        "Sampling speed",
        "Scale study",
        "## Recommendation",
        "NEnv (F)",
        "## Time per step",
    ] {
        assert!(md.contains(part), "report.md lacks {part}");
    }
    assert!(r.stdout.contains("index.html"), "{}", r.stdout);
    // Every step is timed, and the steps add up to the wall time.
    let steps = j["steps"].as_array().unwrap();
    assert!(steps
        .iter()
        .any(|s| s["step"].as_str().unwrap().contains("reference render")));
    let total: f64 = steps.iter().map(|s| s["seconds"].as_f64().unwrap()).sum();
    let wall = j["wall_s"].as_f64().unwrap();
    assert!(
        total <= wall + 1e-6 && total > 0.5 * wall,
        "{total} of {wall}"
    );
}

#[test]
fn a_bad_map_is_reported_and_the_others_still_run() {
    let j = report();
    let bad = rows(&j, "bad.hdr");
    assert_eq!(bad.len(), 1, "{bad:?}");
    let e = bad[0]["error"].as_str().unwrap();
    assert!(e.contains("bad.hdr"), "{e}");
    assert!(rows(&j, "tiny.exr").iter().all(|r| r["error"].is_null()));
    let md = std::fs::read_to_string(run().out.join("report.md")).unwrap();
    assert!(md.contains("## bad.hdr") && md.contains("failed:"), "{md}");
}

/// Every `<img>` of the page, decoded from its `data:` URL.
fn embedded_images(html: &str) -> Vec<image::DynamicImage> {
    let mut out = Vec::new();
    let mut rest = html;
    while let Some(i) = rest.find("<img ") {
        rest = &rest[i + 5..];
        let src = rest.find("src=\"").map(|k| &rest[k + 5..]).unwrap();
        let end = src.find('"').unwrap();
        let url = &src[..end];
        let b64 = url
            .strip_prefix("data:image/png;base64,")
            .unwrap_or_else(|| panic!("image not embedded: {}", &url[..url.len().min(60)]));
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(b64)
            .unwrap();
        out.push(image::load_from_memory(&bytes).unwrap());
    }
    out
}

#[test]
fn every_picture_of_the_page_is_embedded_and_decodes() {
    let r = run();
    assert!(r.ok, "{}", r.stderr);
    let html = std::fs::read_to_string(r.out.join("index.html")).unwrap();
    assert!(!html.contains("src=\"http") && !html.contains("href=\"http"));
    let imgs = embedded_images(&html);
    // Plots, the reference render and per method a render and its FLIP map, reconstructions,
    // densities.
    assert!(
        imgs.len() >= 3 + 1 + 2 * METHODS.len() + 1 + 4 + METHODS.len(),
        "{}",
        imgs.len()
    );
    assert!(imgs.iter().all(|i| i.width() > 0 && i.height() > 0));
}

/// Headless Chromium, from Debian's package; installed with apt-get when missing (CI runs as
/// root on a fresh machine).
fn chromium() -> PathBuf {
    let find = || {
        ["chromium", "chromium-browser", "google-chrome"]
            .iter()
            .find_map(|name| {
                std::env::var_os("PATH").and_then(|paths| {
                    std::env::split_paths(&paths)
                        .map(|p| p.join(name))
                        .find(|p| p.is_file())
                })
            })
    };
    if let Some(p) = find() {
        return p;
    }
    let apt = |args: &[&str]| {
        Command::new("apt-get")
            .args(args)
            .env("DEBIAN_FRONTEND", "noninteractive")
            .status()
            .map(|s| s.success())
            .unwrap_or(false)
    };
    let install = [
        "install",
        "-y",
        "-qq",
        "--no-install-recommends",
        "chromium",
    ];
    if !apt(&install) {
        assert!(apt(&["update", "-qq"]), "apt-get update failed");
        assert!(apt(&install), "apt-get install chromium failed");
    }
    find().expect("chromium installed")
}

#[test]
fn the_page_opens_in_headless_chromium_with_every_picture() {
    let r = run();
    assert!(r.ok, "{}", r.stderr);
    let browser = chromium();
    let html = std::fs::read_to_string(r.out.join("index.html")).unwrap();
    let n = embedded_images(&html).len();
    // A copy of the page with a probe that counts, after load, the images the browser decoded.
    let probe = r#"<script>window.addEventListener('load',()=>{const a=[...document.images];
document.body.setAttribute('data-decoded',a.filter(i=>i.complete&&i.naturalWidth>0).length+'/'+a.length);});</script></body>"#;
    let dir = tempfile::tempdir().unwrap();
    let page = dir.path().join("probe.html");
    std::fs::write(&page, html.replace("</body>", probe)).unwrap();
    let common = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--hide-scrollbars",
        "--virtual-time-budget=10000",
    ];
    let dom = Command::new(&browser)
        .args(common)
        .arg("--dump-dom")
        .arg(format!("file://{}", page.display()))
        .output()
        .unwrap();
    let dom_text = String::from_utf8_lossy(&dom.stdout);
    assert!(
        dom_text.contains(&format!("data-decoded=\"{n}/{n}\"")),
        "the browser did not decode all {n} pictures: {}",
        String::from_utf8_lossy(&dom.stderr)
    );
    let shot = dir.path().join("shot.png");
    let status = Command::new(&browser)
        .args(common)
        .arg("--window-size=1280,1600")
        .arg(format!("--screenshot={}", shot.display()))
        .arg(format!("file://{}", r.out.join("index.html").display()))
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let img = image::open(&shot).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (1280, 1600));
    // Not a blank page: text and pictures make many distinct shades.
    let mut shades: Vec<u8> = img.pixels().map(|p| p[0] / 8).collect();
    shades.sort_unstable();
    shades.dedup();
    assert!(shades.len() > 16, "the screenshot looks blank");
}

#[test]
fn bad_arguments_are_one_line_errors() {
    let d = tempfile::tempdir().unwrap();
    for (args, want) in [
        (
            vec!["eval", "x.hdr", "--out", "o", "--methods", "sobol"],
            "sobol",
        ),
        (
            vec!["eval", "x.hdr", "--out", "o", "--budget-s=-1"],
            "--budget-s",
        ),
        (
            vec!["eval", "x.hdr", "--out", "o", "--scene", "nope.toml"],
            "nope.toml",
        ),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_nenv"))
            .args(&args)
            .current_dir(d.path())
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && e.contains(want), "{args:?}: {e}");
        assert_eq!(e.trim().lines().count(), 1, "{e}");
        assert!(
            !d.path().join("o").exists(),
            "nothing is written on a bad argument"
        );
    }
}

/// The bias measure keeps a smooth approximation out of the recommendation: a one-band SH
/// (a constant environment, the map's mean) renders the tiny scene with less noise than `pc`
/// (the tiny map's sun is one very bright pixel), so a noise-only tolerance would take it; but
/// its block means stay wrong where the sun casts its shadow.
#[test]
fn a_smooth_biased_method_is_not_recommended() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    setup(d);
    let o = Command::new(env!("CARGO_BIN_EXE_nenv"))
        .args([
            "eval",
            "tiny.exr",
            "--scene",
            "scene.toml",
            "--methods",
            "pc,hier,sh:1",
        ])
        .args([
            "--spp",
            "32",
            "--reference-spp",
            "256",
            "--render-size",
            "96x64",
            "--recon-size",
            "32x16",
        ])
        .args([
            "--speed-time-s",
            "0.01",
            "--model-search",
            "none",
            "--threads",
            "2",
        ])
        .args(["--out", "rep", "-q"])
        .current_dir(d)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("rep/report.json")).unwrap()).unwrap();
    let tiny = rows(&j, "tiny.exr");
    let get = |m: &str, k: &str| {
        tiny.iter().find(|r| r["method"] == m).unwrap()[k]
            .as_f64()
            .unwrap()
    };
    let rec = &j["recommendations"][0];
    let pc = j["pc_relmse"]["tiny.exr"].as_f64().unwrap();
    let max_relmse = rec["max_relmse"].as_f64().unwrap();
    assert!((max_relmse - 1.25 * pc).abs() < 1e-12);
    let pc_bias = get("pc", "render_bias_equal_spp");
    assert_eq!(rec["pc_bias"].as_f64(), Some(pc_bias));
    // pc's block means average its noise away.
    assert!(pc_bias < 0.1 * pc, "{rec}");
    // The flaw: the constant environment passes the noise test (at 32 spp the sun pixel
    // leaves pc with several times the constant's relMSE)...
    assert!(
        get("sh:1", "render_relmse_equal_spp") < 0.5 * max_relmse,
        "{rec}"
    );
    // ...but not the bias test: its block error is many times pc's (the bar is 3x).
    assert!(
        get("sh:1", "render_bias_equal_spp") > 4.0 * pc_bias,
        "{rec}"
    );
    let names = |k: &str| -> Vec<String> {
        rec[k]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap().to_string())
            .collect()
    };
    assert!(
        names("bias_above_bar").contains(&"sh:1".to_string()),
        "{rec}"
    );
    assert!(
        !names("bias_above_bar").contains(&"pc".to_string()),
        "{rec}"
    );
    assert!(
        !names("within_tolerance").contains(&"sh:1".to_string()),
        "{rec}"
    );
    assert!(
        names("within_tolerance").contains(&"pc".to_string()),
        "{rec}"
    );
    for k in ["fastest", "smallest", "most_efficient"] {
        assert_ne!(rec[k].as_str(), Some("sh:1"), "{k}: {rec}");
    }
    let md = std::fs::read_to_string(d.join("rep/report.md")).unwrap();
    assert!(md.contains("bias measure") && md.contains("8x8"), "{md}");
}

/// The scale study compares samplers: the flow's row counts its own graphs, not the image that
/// `neural/image` also holds.
#[test]
fn the_scale_study_counts_the_flows_own_bytes() {
    let j = report();
    let dir = repo().join("assets/models/noon_grass_1k-tiny");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("nenv.json")).unwrap()).unwrap();
    let flow: u64 = ["flow_sample", "flow_pdf"]
        .iter()
        .map(|k| {
            std::fs::metadata(dir.join(manifest["files"][k].as_str().unwrap()))
                .unwrap()
                .len()
        })
        .sum();
    let with_image = rows(&j, "tiny.exr")
        .into_iter()
        .find(|r| r["method"] == "neural/image")
        .unwrap()["memory_bytes"]
        .as_u64()
        .unwrap();
    assert!(with_image > flow, "neural/image holds the image too");
    let neural: Vec<&serde_json::Value> = j["scale"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["method"] == "neural/image")
        .collect();
    assert_eq!(neural.len(), 2, "{}", j["scale"]);
    for s in neural {
        assert_eq!(s["memory_bytes"].as_u64(), Some(flow), "{s}");
    }
    // The crossover sentence names the flow's own size.
    let md = std::fs::read_to_string(run().out.join("report.md")).unwrap();
    let kib = format!("`neural/image`'s {:.1} KiB", flow as f64 / 1024.0);
    assert!(md.contains(&kib), "{kib} not in the scale study:\n{md}");
}

/// Hidden working folders `nenv eval` leaves beside its output (none once it is done).
fn leftovers(d: &std::path::Path) -> Vec<String> {
    std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".nenv-eval-"))
        .collect()
}

fn quick_eval(d: &std::path::Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_nenv"))
        .args([
            "eval",
            "tiny.exr",
            "--methods",
            "pc",
            "--recon-size",
            "16x8",
        ])
        .args(["--speed-time-s", "0.01", "--model-search", "none", "-q"])
        .args(extra)
        .current_dir(d)
        .output()
        .unwrap()
}

#[test]
fn an_existing_report_is_replaced_only_with_force() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    setup(d);
    std::fs::create_dir(d.join("rep")).unwrap();
    std::fs::write(d.join("rep/stale.txt"), b"old").unwrap();
    // A folder that is not a report is never replaced, --force or not.
    let o = quick_eval(d, &["--out", "rep", "--force"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.code() == Some(1)
            && e.contains("rep: is not a report folder (it has no report.json)"),
        "{e}"
    );
    assert_eq!(std::fs::read(d.join("rep/stale.txt")).unwrap(), b"old");
    assert!(leftovers(d).is_empty(), "{:?}", leftovers(d));
    // An earlier report.
    std::fs::write(d.join("rep/report.json"), b"{}").unwrap();
    // Refused before any work, nothing touched.
    let o = quick_eval(d, &["--out", "rep"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("--force") && e.contains("rep"),
        "{e}"
    );
    assert_eq!(e.trim().lines().count(), 1, "{e}");
    assert_eq!(std::fs::read(d.join("rep/stale.txt")).unwrap(), b"old");
    assert!(leftovers(d).is_empty(), "{:?}", leftovers(d));
    // An input inside the folder that --force would replace is refused too.
    std::fs::copy(d.join("tiny.exr"), d.join("rep/in.exr")).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_nenv"))
        .args([
            "eval",
            "rep/in.exr",
            "--methods",
            "pc",
            "--out",
            "rep",
            "--force",
            "-q",
        ])
        .current_dir(d)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("inside the report folder"),
        "{e}"
    );
    assert!(d.join("rep/in.exr").is_file() && d.join("rep/stale.txt").is_file());
    std::fs::remove_file(d.join("rep/in.exr")).unwrap();
    // With --force the folder is replaced as a whole.
    let o = quick_eval(d, &["--out", "rep", "--force"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(d.join("rep/report.json").is_file() && d.join("rep/index.html").is_file());
    assert!(!d.join("rep/stale.txt").exists(), "the old report is gone");
    assert!(leftovers(d).is_empty(), "{:?}", leftovers(d));
    // An empty folder is filled without --force; a file in the way is refused even with it.
    std::fs::create_dir(d.join("empty")).unwrap();
    let o = quick_eval(d, &["--out", "empty"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(d.join("empty/report.md").is_file());
    std::fs::write(d.join("file"), b"x").unwrap();
    let o = quick_eval(d, &["--out", "file", "--force"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("not a folder"), "{e}");
    assert_eq!(std::fs::read(d.join("file")).unwrap(), b"x");
    // Missing parents are created for the report.
    let o = quick_eval(d, &["--out", "a/b/rep"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(d.join("a/b/rep/report.json").is_file());
    assert!(leftovers(&d.join("a/b")).is_empty());
}

/// SIGTERM during the work removes the working folder and the folders made for the report; an
/// old report (with --force) stays as it was.
#[test]
fn an_interrupted_eval_leaves_nothing_behind() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    setup(d);
    std::fs::create_dir(d.join("rep")).unwrap();
    std::fs::write(d.join("rep/stale.txt"), b"old").unwrap();
    std::fs::write(d.join("rep/report.json"), b"{}").unwrap();
    for (out, parent) in [("rep", "."), ("new/rep", "new")] {
        // A reference render long enough to be interrupted in.
        let mut child = Command::new(env!("CARGO_BIN_EXE_nenv"))
            .args([
                "eval",
                "tiny.exr",
                "--scene",
                "scene.toml",
                "--methods",
                "pc",
            ])
            .args(["--reference-spp", "1000000", "--model-search", "none"])
            .args(["--out", out, "--force", "-q", "--threads", "1"])
            .current_dir(d)
            .spawn()
            .unwrap();
        let t = std::time::Instant::now();
        while !d.join(parent).is_dir() || leftovers(&d.join(parent)).is_empty() {
            assert!(t.elapsed().as_secs() < 60, "no working folder appeared");
            assert!(child.try_wait().unwrap().is_none(), "nenv eval ended early");
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        // Let the reference render start.
        std::thread::sleep(std::time::Duration::from_millis(300));
        let kill = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status()
            .unwrap();
        assert!(kill.success());
        let status = child.wait().unwrap();
        assert_eq!(status.code(), Some(143), "{out}: {status:?}");
        assert!(leftovers(d).is_empty(), "{:?}", leftovers(d));
    }
    assert_eq!(std::fs::read(d.join("rep/stale.txt")).unwrap(), b"old");
    assert!(
        !d.join("new").exists(),
        "the folder made for the report is removed"
    );
}
