//! The per-map contract: `nenv train` and `nenv eval --each` over a list of maps, and the
//! `nenv batch` runner that fans it out over a Dask cluster.
//!
//! - **The list**: the map arguments, each a map file, a folder (its `.hdr` and `.exr` files, by
//!   name), a glob in the file name (`maps/*_1k.hdr`, quoted) or a manifest (`.txt`, `.list`:
//!   one path a line, relative to the manifest, `#` comments), in that order, each map once.
//!   `--list` prints it as JSON lines; every runner uses the same order, so index I is the same
//!   map everywhere.
//! - **One folder per map** in `--out LIB`: `STEM-SHA12-KEY8`, from the map's SHA-256 and a key
//!   of the recipe (the arguments that change the result) and nenv's version, so another recipe
//!   or another nenv writes beside it, never over it. The folder appears whole
//!   ([`crate::output::Plan::whole_folder`] / `publish`): it exists only when the map is done.
//! - **A done map is skipped** (its result reused); **a failed map is a row** (`LIB/rows/`, with
//!   its error) and the others go on; an interrupted run resumes where it stopped (a training
//!   killed after its networks were saved resumes from `DIR.checkpoint.pt`).
//! - **`--index I`** (else `$SLURM_ARRAY_TASK_ID`, else `$JOB_COMPLETION_INDEX`) runs only the
//!   I-th map (from 0): a job array needs no extra code. Such a run stops (SIGTERM, cleaning up)
//!   when the process that started it dies, so a killed worker leaves no half-written folder.
//! - **`--summary`** merges what is done into `LIB/batch.json` and `LIB/batch.md` (per map: status,
//!   error, cost: CPU seconds, peak memory, output bytes; for `train` the model's KL and PSNR),
//!   and for `eval` the dataset report `LIB/report/` (report.json, report.md, index.html with mean,
//!   standard deviation, median and extremes over the maps). A run over the whole list ends with it.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

use super::{eval, train};

/// The options of a run over a list of maps.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct ListArgs {
    /// Run only the I-th map of the list (from 0) [default: $SLURM_ARRAY_TASK_ID, else
    /// $JOB_COMPLETION_INDEX, when set].
    #[arg(long, value_name = "I")]
    pub index: Option<usize>,
    /// Print the list (index, map, output folder, whether done) as JSON lines; run nothing.
    #[arg(long, conflicts_with_all = ["summary", "index"])]
    pub list: bool,
    /// Run nothing: merge the finished maps into LIB/batch.json (and, for eval, LIB/report).
    #[arg(long, conflicts_with = "index")]
    pub summary: bool,
}

impl ListArgs {
    fn any(&self) -> bool {
        self.index.is_some() || self.list || self.summary
    }
}

/// `nenv train`: one map, or a list of maps into a library folder.
#[derive(clap::Args)]
pub struct TrainListArgs {
    #[command(flatten)]
    pub train: train::Args,
    /// More maps. With several maps, a folder, a glob or a manifest file (.txt, .list), --out is
    /// a library folder with one model folder per map (see docs/batch.md).
    #[arg(value_name = "MORE")]
    pub more: Vec<PathBuf>,
    #[command(flatten)]
    pub list: ListArgs,
}

/// `nenv eval`: one report over the maps, or with `--each` one report per map.
#[derive(clap::Args)]
pub struct EvalListArgs {
    #[command(flatten)]
    pub eval: eval::EvalArgs,
    /// One report folder per map in --out (a library folder, see docs/batch.md), and the dataset
    /// report over them in DIR/report; the maps may be folders, globs or manifest files.
    #[arg(long)]
    pub each: bool,
    #[command(flatten)]
    pub list: ListArgs,
}

/// What a list run does for each map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Train,
    Eval,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Train => "train",
            Kind::Eval => "eval",
        }
    }

    /// The file a finished folder of this kind holds.
    fn marker(self) -> &'static str {
        match self {
            Kind::Train => crate::output::FolderKind::Model.marker(),
            Kind::Eval => crate::output::FolderKind::Report.marker(),
        }
    }
}

/// A list run: the kind, the recipe, and how to run one map.
struct Job<'a> {
    kind: Kind,
    lib: PathBuf,
    /// The arguments that change a result, as text (the key of the folders).
    recipe: String,
    /// What else the key holds: for training, the trainer's resolved settings.
    resolved: String,
    train: Option<&'a train::Args>,
    eval: Option<&'a eval::EvalArgs>,
}

pub fn run_train(args: TrainListArgs) -> Result<()> {
    let t = &args.train;
    let many = !args.more.is_empty() || args.list.any() || is_list_spec(&t.map);
    if !many {
        return train::run(args.train);
    }
    if t.force {
        bail!("--force: not with a list of maps (a done map is skipped; remove its folder to redo it)");
    }
    if t.resume.is_some() {
        bail!(
            "--resume: not with a list of maps (a map whose networks were saved resumes by itself)"
        );
    }
    let mut specs = vec![t.map.clone()];
    specs.extend(args.more.iter().cloned());
    // The trainer's resolved settings are part of the key: a config whose settings change
    // (a new nenv_train) gives new folders instead of reusing models of the old recipe.
    let resolved = super::train::resolved_recipe(t)?;
    let recipe = format!(
        "config={} parts={} res={:?} set={:?} replace_invalid={}",
        t.config,
        t.parts,
        t.res.map(|r| (r.0, r.1)),
        t.set,
        t.replace_invalid
    );
    let job = Job {
        kind: Kind::Train,
        lib: t.out.clone(),
        recipe,
        resolved,
        train: Some(t),
        eval: None,
    };
    run_list(&job, &specs, &args.list)
}

pub fn run_eval(args: EvalListArgs) -> Result<()> {
    if !args.each {
        if args.list.any() {
            bail!("--index, --list and --summary need --each (one report per map)");
        }
        return eval::run(args.eval);
    }
    let e = &args.eval;
    if e.force {
        bail!("--force: not with --each (a done map is skipped; remove its folder to redo it)");
    }
    // The recipe: every option but the maps, the output and what does not change the numbers.
    let mut r = e.clone();
    r.maps.clear();
    r.out = PathBuf::new();
    r.quiet = false;
    r.threads = 0;
    r.cache = None;
    let job = Job {
        kind: Kind::Eval,
        lib: e.out.clone(),
        recipe: format!("{r:?}"),
        resolved: String::new(),
        train: None,
        eval: Some(e),
    };
    run_list(&job, &e.maps, &args.list)
}

/// Whether a map argument names a list (a folder, a manifest, a glob) rather than one map.
fn is_list_spec(p: &Path) -> bool {
    p.is_dir() || is_manifest(p) || (has_wildcards(p) && !p.exists())
}

fn is_manifest(p: &Path) -> bool {
    matches!(
        p.extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref(),
        Some("txt" | "list" | "lst")
    )
}

fn is_map_name(p: &Path) -> bool {
    matches!(
        p.extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref(),
        Some("hdr" | "exr")
    )
}

fn has_wildcards(p: &Path) -> bool {
    p.to_string_lossy().contains(['*', '?', '['])
}

/// Whether `name` matches the shell pattern `pat` (`*`, `?`, `[abc]`, `[a-z]`, `[!x]`).
fn wildcard_match(pat: &[char], name: &[char]) -> bool {
    match pat.first() {
        None => name.is_empty(),
        Some('*') => (0..=name.len()).any(|i| wildcard_match(&pat[1..], &name[i..])),
        Some('?') => !name.is_empty() && wildcard_match(&pat[1..], &name[1..]),
        Some('[') => {
            let Some(end) = pat.iter().skip(2).position(|&c| c == ']').map(|i| i + 2) else {
                return name.first() == Some(&'[') && wildcard_match(&pat[1..], &name[1..]);
            };
            let Some(&c) = name.first() else {
                return false;
            };
            let (negate, set) = match pat[1] {
                '!' | '^' => (true, &pat[2..end]),
                _ => (false, &pat[1..end]),
            };
            let mut hit = false;
            let mut i = 0;
            while i < set.len() {
                if i + 2 < set.len() && set[i + 1] == '-' {
                    hit |= (set[i]..=set[i + 2]).contains(&c);
                    i += 3;
                } else {
                    hit |= set[i] == c;
                    i += 1;
                }
            }
            hit != negate && wildcard_match(&pat[end + 1..], &name[1..])
        }
        Some(&p) => name.first() == Some(&p) && wildcard_match(&pat[1..], &name[1..]),
    }
}

/// The files of `dir` (sorted by name) that `keep` accepts.
fn files_of(dir: &Path, keep: impl Fn(&Path) -> bool) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir)
        .map_err(nenv_core::io::plain_os_error)
        .with_context(|| format!("{}: cannot read the folder", dir.display()))?;
    let mut v: Vec<PathBuf> = rd
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_file() && keep(p))
        .collect();
    v.sort();
    Ok(v)
}

/// The maps the arguments name, in order, each once (see the module's documentation).
pub fn resolve(specs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out: Vec<PathBuf> = Vec::new();
    for spec in specs {
        let found = if spec.is_dir() {
            let v = files_of(spec, is_map_name)?;
            if v.is_empty() {
                bail!(
                    "{}: no maps (.hdr or .exr files) in this folder",
                    spec.display()
                );
            }
            v
        } else if is_manifest(spec) {
            read_manifest(spec)?
        } else if has_wildcards(spec) && !spec.exists() {
            let dir = crate::output::parent_dir(spec);
            if has_wildcards(&dir) {
                bail!("{}: wildcards only in the file name", spec.display());
            }
            let pat: Vec<char> = spec
                .file_name()
                .map(|n| n.to_string_lossy().chars().collect())
                .unwrap_or_default();
            let v = files_of(&dir, |p| {
                let n: Vec<char> = p
                    .file_name()
                    .map(|n| n.to_string_lossy().chars().collect())
                    .unwrap_or_default();
                wildcard_match(&pat, &n)
            })?;
            if v.is_empty() {
                bail!("{}: matches no file", spec.display());
            }
            // `dir/x` for a bare pattern: written as the user would.
            v.into_iter()
                .map(|p| match spec.parent() {
                    Some(d) if d.as_os_str().is_empty() => {
                        PathBuf::from(p.file_name().unwrap_or_default())
                    }
                    _ => p,
                })
                .collect()
        } else {
            vec![spec.clone()]
        };
        for p in found {
            if !out.contains(&p) {
                out.push(p);
            }
        }
    }
    Ok(out)
}

/// The paths of a manifest: one a line, blank lines and `#` comments skipped, relative paths
/// taken from the manifest's folder.
fn read_manifest(path: &Path) -> Result<Vec<PathBuf>> {
    let text = nenv_core::io::read_input_text(path, "manifest", 64 << 20)?;
    let base = crate::output::parent_dir(path);
    let v: Vec<PathBuf> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let p = PathBuf::from(l);
            if p.is_absolute() || base == Path::new(".") {
                p
            } else {
                base.join(p)
            }
        })
        .collect();
    if v.is_empty() {
        bail!("{}: the manifest lists no map", path.display());
    }
    Ok(v)
}

/// The index to run alone: `--index`, else the job array's variables.
fn index_to_run(explicit: Option<usize>) -> Result<Option<(usize, &'static str)>> {
    if let Some(i) = explicit {
        return Ok(Some((i, "--index")));
    }
    for var in ["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"] {
        if let Ok(v) = std::env::var(var) {
            let v = v.trim();
            if v.is_empty() {
                continue;
            }
            let i: usize = v
                .parse()
                .map_err(|_| anyhow::anyhow!("${var}={v:?}: not an index (0, 1, 2, ...)"))?;
            return Ok(Some((i, var)));
        }
    }
    Ok(None)
}

/// The model folders under `root` trained on the map of SHA-256 `sha` (their manifest's
/// `source.sha256`: the rule `nenv eval` finds them by), sorted.
fn models_of(root: &Path, sha: &str) -> Vec<String> {
    let Ok(rd) = std::fs::read_dir(root) else {
        return Vec::new();
    };
    let mut v: Vec<String> = rd
        .flatten()
        .map(|e| e.path())
        .filter(|d| {
            std::fs::read_to_string(d.join("nenv.json"))
                .ok()
                .and_then(|t| serde_json::from_str::<Value>(&t).ok())
                .and_then(|m| m["source"]["sha256"].as_str().map(str::to_ascii_lowercase))
                .is_some_and(|s| s == sha)
        })
        .map(|d| d.display().to_string())
        .collect();
    v.sort();
    v
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The folder name of a map: its stem (letters, digits, `-`, `_`, `.`), the first 12 digits of
/// its SHA-256 and 8 of the key of the recipe and nenv's version.
fn folder_name(map: &Path, sha: &str, key: &str) -> String {
    let stem: String = map
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "map".into())
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    let stem = stem.trim_start_matches('.');
    let stem = if stem.is_empty() { "map" } else { stem };
    format!("{stem}-{}-{}", &sha[..12], &key[..8])
}

/// One map of the list, as far as it is known before running it.
struct Entry {
    index: usize,
    map: PathBuf,
    /// The SHA-256, or why the map cannot be read.
    sha: std::result::Result<String, String>,
}

impl Job<'_> {
    fn version(&self) -> &'static str {
        env!("CARGO_PKG_VERSION")
    }

    /// The key of the recipe and nenv's version (hex).
    fn key(&self) -> String {
        let resolved = if self.resolved.is_empty() {
            String::new()
        } else {
            format!("\n{}", self.resolved)
        };
        sha256_hex(
            format!(
                "{}\n{}{resolved}\nnenv {}",
                self.kind.name(),
                self.recipe,
                self.version()
            )
            .as_bytes(),
        )
    }

    /// The key of one map's folder: the recipe's, and for an evaluation the trained models it
    /// will find for the map (a model trained later is a new evaluation, not a done one).
    fn map_key(&self, sha: &str) -> String {
        let Some(e) = self.eval else {
            return self.key();
        };
        let mut models: Vec<String> = e.models.iter().map(|m| m.display().to_string()).collect();
        if let Some(root) = &e.model_search {
            models.extend(models_of(root, sha));
        }
        if models.is_empty() {
            return self.key();
        }
        sha256_hex(format!("{}\nmodels {models:?}", self.key()).as_bytes())
    }

    fn entry(&self, index: usize, map: &Path) -> Entry {
        let sha = nenv_core::io::sha256_file(map).map_err(|e| e.to_string());
        Entry {
            index,
            map: map.to_path_buf(),
            sha,
        }
    }

    fn name(&self, e: &Entry) -> Option<String> {
        e.sha
            .as_ref()
            .ok()
            .map(|sha| folder_name(&e.map, sha, &self.map_key(sha)))
    }

    fn rows_dir(&self) -> PathBuf {
        self.lib.join("rows")
    }

    fn done(&self, name: &str) -> bool {
        self.lib.join(name).join(self.kind.marker()).is_file()
    }
}

fn run_list(job: &Job, specs: &[PathBuf], opts: &ListArgs) -> Result<()> {
    let maps = resolve(specs)?;
    if opts.list {
        for (i, m) in maps.iter().enumerate() {
            let e = job.entry(i, m);
            let name = job.name(&e);
            crate::say!(
                "{}",
                json!({
                    "index": i,
                    "map": m.display().to_string(),
                    "name": name,
                    "folder": name.as_ref().map(|n| job.lib.join(n).display().to_string()),
                    "done": name.as_deref().is_some_and(|n| job.done(n)),
                    "error": e.sha.as_ref().err(),
                })
            );
        }
        return Ok(());
    }
    if opts.summary {
        return summary(job, &maps);
    }
    let index = index_to_run(opts.index)?;
    if let Some((i, from)) = index {
        if i >= maps.len() {
            bail!(
                "{from} {i}: the list has {} maps (indices 0..={})",
                maps.len(),
                maps.len().saturating_sub(1)
            );
        }
    }
    std::fs::create_dir_all(&job.lib)
        .map_err(nenv_core::io::plain_os_error)
        .with_context(|| format!("{}: cannot create the library folder", job.lib.display()))?;
    if let Some((i, _)) = index {
        stop_with_parent();
        let row = run_one(job, &job.entry(i, &maps[i]))?;
        if row["status"] == "failed" {
            bail!(
                "{}: {}",
                maps[i].display(),
                row["error"].as_str().unwrap_or("failed")
            );
        }
        return Ok(());
    }
    for (i, m) in maps.iter().enumerate() {
        run_one(job, &job.entry(i, m))?;
    }
    summary(job, &maps)
}

/// A run of one map of a job array ends when the process that started it does (a Dask worker
/// killed, a job step cancelled): the kernel sends SIGTERM, and the signal handler removes the
/// half-written folder and stops the trainer.
fn stop_with_parent() {
    #[cfg(target_os = "linux")]
    {
        let _ =
            rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM));
    }
}

/// CPU seconds (user + system) and peak resident memory (bytes) of this process and of the
/// children it waited for.
fn usage() -> (f64, u64) {
    let get = |who| {
        // SAFETY: getrusage only writes the struct it is given.
        let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
        let ok = unsafe { libc::getrusage(who, &mut ru) } == 0;
        if !ok {
            return (0.0, 0);
        }
        let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
        (
            secs(ru.ru_utime) + secs(ru.ru_stime),
            (ru.ru_maxrss.max(0) as u64) * 1024,
        )
    };
    let (a, ma) = get(libc::RUSAGE_SELF);
    let (b, mb) = get(libc::RUSAGE_CHILDREN);
    (a + b, ma.max(mb))
}

/// The bytes of the files under `dir`.
fn tree_bytes(dir: &Path) -> u64 {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return 0;
    };
    rd.flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => tree_bytes(&e.path()),
            Ok(t) if t.is_file() => e.metadata().map(|m| m.len()).unwrap_or(0),
            _ => 0,
        })
        .sum()
}

/// What the model's manifest measured (KL on 512x256 cells and on the map's texels, PSNR).
fn model_metrics(dir: &Path) -> Value {
    let read = || -> Option<Value> {
        let text = std::fs::read_to_string(dir.join("nenv.json")).ok()?;
        let m: Value = serde_json::from_str(&text).ok()?;
        let metrics = m.get("metrics")?;
        // A budget stopped a part before its last step: not the recipe's model.
        let cut_short = ["flow", "radiance"]
            .iter()
            .any(|p| m["training"][p]["cut_short"].as_bool() == Some(true));
        Some(json!({
            "kl": metrics.get("kl"),
            "kl_native": metrics.get("kl_native"),
            "psnr_db": metrics.get("psnr_db"),
            "train_wall_s": m["training"]["flow"]["wall_s"].as_f64().unwrap_or(0.0)
                + m["training"]["radiance"]["wall_s"].as_f64().unwrap_or(0.0),
            "flow_iterations": m["training"]["flow"]["iterations"],
            "cut_short": cut_short,
        }))
    };
    read().unwrap_or(Value::Null)
}

fn host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}

/// Runs one map (or skips it when done); writes and returns its row. Errors of the map are in
/// the row; an error returned is the library's (its rows cannot be written).
fn run_one(job: &Job, e: &Entry) -> Result<Value> {
    let shown = e.map.display().to_string();
    let sha = match &e.sha {
        Ok(s) => s.clone(),
        Err(err) => {
            crate::note!("[{}] failed {shown}: {err}", e.index);
            return Ok(json!({"index": e.index, "map": shown, "status": "failed", "error": err}));
        }
    };
    let name = folder_name(&e.map, &sha, &job.map_key(&sha));
    let dir = job.lib.join(&name);
    let row_path = job.rows_dir().join(format!("{name}.json"));
    if job.done(&name) {
        crate::note!("[{}] skipped {shown}: {} is done", e.index, dir.display());
        let mut row = std::fs::read_to_string(&row_path)
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            .unwrap_or_else(
                || json!({"map": shown, "folder": dir.display().to_string(), "status": "done"}),
            );
        row["index"] = json!(e.index);
        row["skipped"] = json!(true);
        return Ok(row);
    }
    crate::note!(
        "[{}] {} {shown} -> {}",
        e.index,
        job.kind.name(),
        dir.display()
    );
    let (cpu0, _) = usage();
    let t0 = Instant::now();
    let result = match job.kind {
        Kind::Train => train_map(job, &e.map, &dir),
        Kind::Eval => eval_map(job, &e.map, &dir),
    };
    let wall = t0.elapsed().as_secs_f64();
    let (cpu1, rss) = usage();
    let done = job.done(&name);
    let error = result.err().map(|err| crate::output::error_chain(&err));
    // A folder published meanwhile by another run of the same map (a retried task) is done.
    let status = if error.is_none() || (done && job.kind == Kind::Train) {
        "done"
    } else {
        "failed"
    };
    let mut row = json!({
        "index": e.index,
        "map": shown,
        "sha256": sha,
        "kind": job.kind.name(),
        "recipe": job.recipe,
        "nenv_version": job.version(),
        "name": name,
        "folder": dir.display().to_string(),
        "status": status,
        "error": error,
        "wall_s": wall,
        "cpu_s": cpu1 - cpu0,
        "peak_rss_bytes": rss,
        "output_bytes": if done { tree_bytes(&dir) } else { 0 },
        "host": host(),
    });
    if job.kind == Kind::Train && done {
        row["model"] = model_metrics(&dir);
        // The checkpoint of an earlier, interrupted run of this map is spent.
        if !job.train.is_some_and(|t| t.keep_checkpoint) {
            let _ = std::fs::remove_file(train::checkpoint_path(&dir));
        }
    }
    std::fs::create_dir_all(job.rows_dir())
        .map_err(nenv_core::io::plain_os_error)
        .with_context(|| format!("{}: cannot create", job.rows_dir().display()))?;
    let text = serde_json::to_string_pretty(&row)?;
    nenv_core::io::write_bytes(&row_path, text.as_bytes())?;
    match (&row["error"], status) {
        (Value::String(err), "failed") => crate::note!("[{}] failed {shown}: {err}", e.index),
        _ => crate::note!(
            "[{}] done {shown} ({wall:.0} s, {:.0} CPU s)",
            e.index,
            cpu1 - cpu0
        ),
    }
    Ok(row)
}

fn train_map(job: &Job, map: &Path, dir: &Path) -> Result<()> {
    let mut a = job.train.expect("a training job").clone();
    a.map = map.to_path_buf();
    a.out = dir.to_path_buf();
    a.force = false;
    // Networks saved by an interrupted run of this map (same folder name: same map, recipe and
    // nenv) are exported instead of trained again.
    let ckpt = train::checkpoint_path(dir);
    if ckpt.is_file() {
        crate::note!("resuming from {}", ckpt.display());
        a.resume = Some(ckpt);
    }
    train::run(a)
}

fn eval_map(job: &Job, map: &Path, dir: &Path) -> Result<()> {
    // A map that does not load fails here, before a report folder exists (so a later run tries
    // it again).
    super::load_map_for_cli(map, false)?;
    let mut a = job.eval.expect("an evaluation job").clone();
    a.maps = vec![map.to_path_buf()];
    a.out = dir.to_path_buf();
    a.force = false;
    eval::run(a)
}

/// The rows of the list as they stand (done, failed, or not run yet), in the list's order.
fn rows_of(job: &Job, maps: &[PathBuf]) -> Vec<Value> {
    maps.iter()
        .enumerate()
        .map(|(i, m)| {
            let e = job.entry(i, m);
            let shown = m.display().to_string();
            let Some(name) = job.name(&e) else {
                let err = e.sha.err().unwrap_or_default();
                return json!({"index": i, "map": shown, "status": "failed", "error": err});
            };
            let stored = std::fs::read_to_string(job.rows_dir().join(format!("{name}.json")))
                .ok()
                .and_then(|t| serde_json::from_str::<Value>(&t).ok());
            let done = job.done(&name);
            let mut row = match stored {
                Some(r) => r,
                None => json!({"map": shown, "name": name,
                    "folder": job.lib.join(&name).display().to_string()}),
            };
            row["index"] = json!(i);
            row["map"] = json!(shown);
            if done {
                // The folder is the truth: a stored failure followed by a success elsewhere.
                if row["status"] != "done" && row["status"] != "failed" || job.kind == Kind::Train {
                    row["status"] = json!("done");
                }
            } else if row["status"] != "failed" {
                row["status"] = json!("pending");
            }
            row
        })
        .collect()
}

fn summary(job: &Job, maps: &[PathBuf]) -> Result<()> {
    let rows = rows_of(job, maps);
    let count = |s: &str| rows.iter().filter(|r| r["status"] == s).count();
    let (done, failed, pending) = (count("done"), count("failed"), count("pending"));
    let sum = |k: &str| rows.iter().filter_map(|r| r[k].as_f64()).sum::<f64>();
    let peak = rows
        .iter()
        .filter_map(|r| r["peak_rss_bytes"].as_u64())
        .max()
        .unwrap_or(0);
    let kl = nenv_eval::dataset::Stat::of(
        rows.iter()
            .filter(|r| r["status"] == "done")
            .filter_map(|r| r["model"]["kl"].as_f64()),
    );
    let summary = json!({
        "kind": job.kind.name(),
        "recipe": job.recipe,
        "resolved": serde_json::from_str::<Value>(&job.resolved).unwrap_or(Value::Null),
        "nenv_version": job.version(),
        "key": &job.key()[..8],
        "maps": rows.len(),
        "done": done,
        "failed": failed,
        "pending": pending,
        "cpu_s": sum("cpu_s"),
        "wall_s": sum("wall_s"),
        "output_bytes": sum("output_bytes"),
        "peak_rss_bytes": peak,
        "model_kl": kl,
        "rows": rows,
    });
    nenv_core::io::write_bytes(
        &job.lib.join("batch.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    nenv_core::io::write_bytes(
        &job.lib.join("batch.md"),
        batch_md(job, &summary).as_bytes(),
    )?;
    let mut report_line = String::new();
    if job.kind == Kind::Eval {
        report_line = dataset_report(job, &rows)?;
    }
    crate::say!(
        "{} maps: {done} done, {failed} failed, {pending} not run; {:.0} CPU s, peak {:.0} MiB, \
         {:.1} MiB written; wrote {}{report_line}",
        rows.len(),
        sum("cpu_s"),
        peak as f64 / (1u64 << 20) as f64,
        sum("output_bytes") / (1u64 << 20) as f64,
        job.lib.join("batch.json").display()
    );
    if let Some(k) = kl {
        crate::say!(
            "model KL(F||I) (512x256 cells) over {} maps: median {:.4}, max {:.4}",
            k.n,
            k.median,
            k.max
        );
    }
    if failed > 0 {
        let first = rows
            .iter()
            .find(|r| r["status"] == "failed")
            .map(|r| {
                format!(
                    "{}: {}",
                    r["map"].as_str().unwrap_or(""),
                    r["error"].as_str().unwrap_or("")
                )
            })
            .unwrap_or_default();
        bail!(
            "{failed} of {} maps failed ({} names each; the first: {first})",
            rows.len(),
            job.lib.join("batch.json").display()
        );
    }
    Ok(())
}

fn batch_md(job: &Job, s: &Value) -> String {
    use std::fmt::Write as _;
    let mut out = format!(
        "# nenv {} over {} maps\n\nRecipe: `{}` (nenv {}, key {})  \nDone {}, failed {}, not run {}; \
         {:.0} CPU s in all, peak memory {:.0} MiB, {:.1} MiB written.\n\n",
        job.kind.name(),
        s["maps"],
        job.recipe,
        job.version(),
        s["key"].as_str().unwrap_or(""),
        s["done"],
        s["failed"],
        s["pending"],
        s["cpu_s"].as_f64().unwrap_or(0.0),
        s["peak_rss_bytes"].as_f64().unwrap_or(0.0) / (1u64 << 20) as f64,
        s["output_bytes"].as_f64().unwrap_or(0.0) / (1u64 << 20) as f64,
    );
    let model = job.kind == Kind::Train;
    out.push_str("| # | map | status | wall s | CPU s | peak MiB | output KiB |");
    if model {
        out.push_str(" KL(F\\|\\|I) | PSNR dB |");
    }
    out.push_str(" error |\n|---:|---|---|---:|---:|---:|---:|");
    if model {
        out.push_str("---:|---:|");
    }
    out.push_str("---|\n");
    let f = |v: &Value, d: usize| v.as_f64().map_or("-".to_string(), |x| format!("{x:.d$}"));
    for r in s["rows"].as_array().into_iter().flatten() {
        let _ = write!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} |",
            r["index"],
            r["map"].as_str().unwrap_or(""),
            r["status"].as_str().unwrap_or(""),
            f(&r["wall_s"], 0),
            f(&r["cpu_s"], 0),
            r["peak_rss_bytes"]
                .as_f64()
                .map_or("-".into(), |b| format!("{:.0}", b / 1048576.0)),
            r["output_bytes"]
                .as_f64()
                .map_or("-".into(), |b| format!("{:.0}", b / 1024.0)),
        );
        if model {
            let _ = write!(
                out,
                " {}{} | {} |",
                f(&r["model"]["kl"], 4),
                if r["model"]["cut_short"].as_bool() == Some(true) {
                    " (cut short)"
                } else {
                    ""
                },
                f(&r["model"]["psnr_db"], 2)
            );
        }
        let _ = writeln!(
            out,
            " {} |",
            r["error"].as_str().unwrap_or("").replace('|', "\\|")
        );
    }
    out
}

/// The dataset report `LIB/report` from the per-map reports that are done; returns the note
/// for the summary line.
fn dataset_report(job: &Job, rows: &[Value]) -> Result<String> {
    let mut reports = Vec::new();
    let mut failures = Vec::new();
    for r in rows {
        let map = r["map"].as_str().unwrap_or("").to_string();
        match r["status"].as_str() {
            Some("done") | Some("failed") if r["folder"].is_string() => {
                let dir = PathBuf::from(r["folder"].as_str().unwrap_or(""));
                let path = dir.join("report.json");
                if path.is_file() {
                    reports.push(nenv_eval::Report::read(&path)?);
                } else {
                    failures.push((map, r["error"].as_str().unwrap_or("no report").to_string()));
                }
            }
            Some("failed") => failures.push((map, r["error"].as_str().unwrap_or("").to_string())),
            _ => failures.push((map, "not run yet".to_string())),
        }
    }
    let Some(report) = nenv_eval::Report::merge(reports, failures) else {
        return Ok(String::new());
    };
    let out = job.lib.join("report");
    let mut plan = crate::output::Plan::new(true);
    let folder = plan.whole_folder(&out, crate::output::FolderKind::Report)?;
    let command = crate::output::command_line();
    report
        .write(folder.path(), &command)
        .with_context(|| format!("writing the dataset report into {}", out.display()))?;
    plan.publish(folder)?;
    Ok(format!(
        "; the dataset report in {}",
        out.join("index.html").display()
    ))
}

/// `nenv batch train|eval`: the list on a Dask cluster.
#[derive(clap::Args)]
pub struct BatchArgs {
    /// `train` (one model per map) or `eval` (one report per map and the dataset report).
    #[arg(value_parser = ["train", "eval"])]
    pub kind: String,
    /// Maps: files, folders, globs (quoted) or manifest files, as for `nenv train`.
    #[arg(required = true)]
    pub maps: Vec<PathBuf>,
    /// The library folder (one folder per map, batch.json, and for eval report/).
    #[arg(long)]
    pub out: PathBuf,
    /// A Dask scheduler's address (`tcp://host:8786`) [default: a local cluster].
    #[arg(long, value_name = "ADDRESS")]
    pub scheduler: Option<String>,
    /// Workers of the local cluster [default: one per core].
    #[arg(long, value_name = "N")]
    pub workers: Option<usize>,
    /// Python interpreter with dask and distributed (default: $NENV_PYTHON, else REPO/.venv/bin/python).
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// The arguments of each map's `nenv train` / `nenv eval`, after `--` (e.g. `-- --config fast`).
    #[arg(last = true, value_name = "ARGS")]
    pub args: Vec<String>,
}

pub fn run_batch(args: BatchArgs) -> Result<()> {
    if args.workers == Some(0) {
        bail!("--workers 0: give at least one");
    }
    resolve(&args.maps)?;
    let root = train::project_root()?;
    let py = train::python(args.python.as_deref(), &root)?;
    let script = root.join("python/nenv/batch.py");
    if !script.is_file() {
        bail!(
            "{}: the Dask runner is missing from the checkout",
            script.display()
        );
    }
    let exe = std::env::current_exe().context("cannot find the nenv binary itself")?;
    let mut cmd = std::process::Command::new(&py);
    cmd.arg(&script).arg(&args.kind).arg("--nenv").arg(&exe);
    cmd.arg("--out").arg(&args.out);
    if let Some(s) = &args.scheduler {
        cmd.arg("--scheduler").arg(s);
    }
    if let Some(n) = args.workers {
        cmd.arg("--workers").arg(n.to_string());
    }
    cmd.args(&args.maps);
    cmd.arg("--").args(&args.args);
    let mut child = cmd
        .stdin(std::process::Stdio::null())
        .spawn()
        .with_context(|| format!("{}: cannot run the Dask runner", py.display()))?;
    let watch = crate::output::watch_child(child.id());
    let status = child.wait().context("waiting for the Dask runner");
    drop(watch);
    let status = status?;
    if !status.success() {
        // The runner printed its own one-line error (or the summary said which maps failed).
        crate::output::flush_stdout()?;
        std::process::exit(status.code().unwrap_or(1));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(p: &str, n: &str) -> bool {
        let p: Vec<char> = p.chars().collect();
        let n: Vec<char> = n.chars().collect();
        wildcard_match(&p, &n)
    }

    #[test]
    fn wildcards_match_as_in_the_shell() {
        assert!(m("*.hdr", "noon_grass_1k.hdr"));
        assert!(!m("*.hdr", "noon.exr"));
        assert!(m("*_1k.*", "a_1k.exr"));
        assert!(m("?oon*", "noon.hdr"));
        assert!(m("[a-n]*", "kiara.hdr"));
        assert!(!m("[!a-n]*", "kiara.hdr"));
        assert!(m("a[", "a["));
        assert!(!m("a*b", "acbc"));
    }

    #[test]
    fn folder_names_hold_the_hashes_and_a_clean_stem() {
        let sha = "ab".repeat(32);
        let key = "cd".repeat(32);
        assert_eq!(
            folder_name(Path::new("x/my map.hdr"), &sha, &key),
            "my_map-abababababab-cdcdcdcd"
        );
        assert_eq!(
            folder_name(Path::new(".hdr"), &sha, &key),
            "hdr-abababababab-cdcdcdcd"
        );
    }

    #[test]
    fn lists_come_from_folders_globs_and_manifests_each_map_once() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        for n in ["b.hdr", "a.exr", "c.txt", "d.HDR"] {
            std::fs::write(d.join(n), b"x").unwrap();
        }
        let all = resolve(&[d.to_path_buf()]).unwrap();
        let names: Vec<_> = all
            .iter()
            .map(|p| p.file_name().unwrap().to_str().unwrap())
            .collect();
        assert_eq!(names, ["a.exr", "b.hdr", "d.HDR"]);
        let g = resolve(&[d.join("*.hdr"), d.join("b.hdr")]).unwrap();
        assert_eq!(g, [d.join("b.hdr")]);
        std::fs::write(d.join("list.txt"), "# maps\nb.hdr\n\n/abs/x.exr\n").unwrap();
        let l = resolve(&[d.join("list.txt")]).unwrap();
        assert_eq!(l, [d.join("b.hdr"), PathBuf::from("/abs/x.exr")]);
        let e = resolve(&[d.join("*.png")]).unwrap_err().to_string();
        assert!(e.contains("matches no file"), "{e}");
        std::fs::write(d.join("empty.list"), "# none\n").unwrap();
        let e = resolve(&[d.join("empty.list")]).unwrap_err().to_string();
        assert!(e.contains("lists no map"), "{e}");
    }
}
