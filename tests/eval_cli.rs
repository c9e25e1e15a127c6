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
        let loaded = nenv_core::io::load_map(
            &repo().join("assets/envmaps/noon_grass_1k.hdr"),
            &Default::default(),
        )
        .unwrap();
        let small = nenv_core::prepare::resample_area(&loaded.map, 64, 32).unwrap();
        nenv_core::io::write_exr(&d.join("tiny.exr"), 64, 32, small.pixels()).unwrap();
        std::fs::write(
            d.join("bad.hdr"),
            b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 8 +X",
        )
        .unwrap();
        std::fs::copy(
            repo().join("assets/meshes/spot_low_resolution.obj"),
            d.join("spot.obj"),
        )
        .unwrap();
        std::fs::write(d.join("scene.toml"), SCENE).unwrap();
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
            ok: output.status.success(),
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
    ] {
        assert!(md.contains(part), "report.md lacks {part}");
    }
    assert!(r.stdout.contains("index.html"), "{}", r.stdout);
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
