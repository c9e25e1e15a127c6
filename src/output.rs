//! The output policy of every command, written once.
//!
//! - **Names are taken as given.** A command appends an extension only where it documents one
//!   (`render -o PREFIX` writes `PREFIX.exr` and `PREFIX.png`); nothing is cut at a dot.
//! - **Checked before the work.** [`Plan::file`] and [`Plan::folder`] run before a command loads
//!   or computes anything: missing folders are created (and removed again if the command fails or
//!   is interrupted), the folder is probed for writability, and a known output size is checked
//!   against the free space ([`Plan::need_bytes`]).
//! - **An input is never overwritten** by an output, `--force` or not: not a file named as an
//!   input, and not one implied by an input (a scene's meshes and map, the model-search folder);
//!   an output folder that would be replaced may not hold any of them.
//! - **An existing result is replaced only with `--force`** (the check runs up front and again,
//!   atomically, when the files are moved into place), and `--force` replaces only what the
//!   command itself writes: a regular file for a file output, and for a folder output
//!   ([`Plan::whole_folder`]) only a folder of that command's kind ([`FolderKind`]: a model folder
//!   with its `nenv.json` for `train`, a report folder with its `report.json` for `eval`).
//! - **Outputs follow the umask**: files and folders are created with mode 0666 / 0777 less the
//!   process's umask (0644 / 0755 under 022), replaced files included.
//! - **All or nothing.** Files are written to hidden temporary siblings and moved into place
//!   together by [`Plan::commit`]: an EXR and its PNG appear both or neither. On an error, on
//!   SIGINT, SIGTERM or SIGHUP, the temporary files and the folders created for the outputs are
//!   removed; a signal then exits with 128 + its number (130, 143, 129).
//! - **Standard output**: [`say!`](crate::say) writes a line and turns a write error into an
//!   [`StdoutError`]; `main` exits quietly with 141 (what a shell reports for a process ended by
//!   SIGPIPE, as `cat` and `grep` are) when the reader closed the pipe, and prints the one-line
//!   error with exit 1 otherwise (a full disk).

use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use nenv_core::io::{DirCleanup, DirGuard, Staged};

/// Prints one line on standard output; a failed write returns an [`StdoutError`] from the
/// enclosing function.
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {
        $crate::output::stdout_line(format_args!($($arg)*))?
    };
}

/// Prints one line on standard error; a closed or full standard error is ignored (there is no
/// better place to report it).
#[macro_export]
macro_rules! warn {
    ($($arg:tt)*) => {
        $crate::output::stderr_line(format_args!("warning: {}", format_args!($($arg)*)))
    };
}

/// Prints one line on standard error (a progress note), ignoring failure.
#[macro_export]
macro_rules! note {
    ($($arg:tt)*) => {
        $crate::output::stderr_line(format_args!($($arg)*))
    };
}

/// A failed write to standard output.
#[derive(Debug)]
pub struct StdoutError(pub std::io::Error);

impl fmt::Display for StdoutError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "standard output: {}", self.0)
    }
}

impl std::error::Error for StdoutError {}

/// Writes one line to standard output.
pub fn stdout_line(args: fmt::Arguments) -> Result<()> {
    let mut out = std::io::stdout().lock();
    out.write_fmt(args)
        .and_then(|()| out.write_all(b"\n"))
        .map_err(|e| StdoutError(e).into())
}

/// Flushes standard output (at the end of a command).
pub fn flush_stdout() -> Result<()> {
    std::io::stdout().flush().map_err(|e| StdoutError(e).into())
}

/// Writes one line to standard error, ignoring failure.
pub fn stderr_line(args: fmt::Arguments) {
    let mut err = std::io::stderr().lock();
    let _ = err.write_fmt(args).and_then(|()| err.write_all(b"\n"));
}

/// This process's command line as one string, arguments holding a space in single quotes (what a
/// report records as the command that made it).
pub fn command_line() -> String {
    std::env::args()
        .map(|a| if a.contains(' ') { format!("'{a}'") } else { a })
        .collect::<Vec<_>>()
        .join(" ")
}

/// The error and its causes on one line, skipping a cause whose text the message already holds
/// (library errors about files print their OS cause themselves).
pub fn error_chain(e: &anyhow::Error) -> String {
    let mut msg = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !msg.contains(&c) {
            msg = format!("{msg}: {c}");
        }
    }
    msg.replace('\n', " ")
}

/// Clap's multi-line usage error as one line (without the usage and help hints).
pub fn one_line_usage_error(text: &str) -> String {
    text.lines()
        .map(str::trim)
        .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

/// The exit status for an error: `None` for an ordinary one-line error, `Some(code)` for a closed
/// standard output (quiet).
pub fn quiet_exit_code(e: &anyhow::Error) -> Option<i32> {
    e.chain()
        .find_map(|c| match c.downcast_ref::<StdoutError>() {
            Some(StdoutError(io)) if io.kind() == std::io::ErrorKind::BrokenPipe => Some(141),
            _ => None,
        })
}

/// Runs the report of a command whose results are already in place: if standard output fails
/// (other than a closed pipe), the error says that `what` was written all the same.
pub fn report_written(what: &str, report: impl FnOnce() -> Result<()>) -> Result<()> {
    report().map_err(|e| {
        if quiet_exit_code(&e).is_some() {
            e
        } else {
            e.context(format!("{what} written, but the report failed"))
        }
    })
}

/// Installs the handler of SIGINT, SIGTERM and SIGHUP: it removes the temporary files and the
/// folders created for outputs, then exits with 128 + the signal's number.
pub fn install_signal_cleanup() -> Result<()> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM, SIGHUP])
        .context("cannot install the signal handlers")?;
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            if let Some(sig) = signals.forever().next() {
                stop_child();
                nenv_core::io::abandon_pending();
                signal_hook::low_level::exit(128 + sig);
            }
        })
        .context("cannot start the signal thread")?;
    Ok(())
}

/// The kind of folder a command writes whole ([`Plan::whole_folder`]): with `--force` it replaces
/// an existing folder only if that folder is of the same kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FolderKind {
    /// A trained model (`nenv train`): it holds a `nenv.json` manifest.
    Model,
    /// An evaluation report (`nenv eval`): it holds a `report.json`.
    Report,
}

impl FolderKind {
    /// The file that marks a folder of this kind.
    pub fn marker(self) -> &'static str {
        match self {
            FolderKind::Model => "nenv.json",
            FolderKind::Report => "report.json",
        }
    }

    fn what(self) -> &'static str {
        match self {
            FolderKind::Model => "model folder",
            FolderKind::Report => "report folder",
        }
    }

    fn writer(self) -> &'static str {
        match self {
            FolderKind::Model => "train",
            FolderKind::Report => "eval",
        }
    }
}

/// An output folder being written: the command fills [`FolderOutput::path`] (a hidden sibling of
/// the destination, with [`FolderOutput::scratch`] beside it for working files), and
/// [`Plan::publish`] moves it into place. Dropped unpublished, or on SIGINT/SIGTERM/SIGHUP, the
/// hidden folder is removed with everything in it.
pub struct FolderOutput {
    dest: PathBuf,
    kind: FolderKind,
    scratch: PathBuf,
    staged: PathBuf,
    _interrupt: DirGuard,
}

impl FolderOutput {
    /// Where the folder's content is written until it is published.
    pub fn path(&self) -> &Path {
        &self.staged
    }

    /// A working folder of the command's own (removed with the staged folder; never published).
    pub fn scratch(&self) -> &Path {
        &self.scratch
    }
}

impl Drop for FolderOutput {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.scratch);
    }
}

/// The child process a command waits on (the trainer), for the signal handler to stop first.
struct Child {
    pid: rustix::process::Pid,
    exited: std::sync::Arc<(std::sync::Mutex<bool>, std::sync::Condvar)>,
}

static CHILD: std::sync::Mutex<Option<Child>> = std::sync::Mutex::new(None);
static INTERRUPTED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// How long an interrupted command gives its child to clean up after SIGTERM, before SIGKILL.
const CHILD_GRACE: std::time::Duration = std::time::Duration::from_secs(20);

/// A running child process that an interrupt stops before this process exits (so that nothing
/// it would write can appear after the command has ended). Drop it once the child has been
/// waited for.
pub struct ChildWatch {
    exited: std::sync::Arc<(std::sync::Mutex<bool>, std::sync::Condvar)>,
}

/// Registers the child process `pid` (see [`ChildWatch`]).
pub fn watch_child(pid: u32) -> ChildWatch {
    let exited = std::sync::Arc::new((std::sync::Mutex::new(false), std::sync::Condvar::new()));
    if let Some(pid) = rustix::process::Pid::from_raw(pid as i32) {
        *CHILD.lock().unwrap_or_else(|e| e.into_inner()) = Some(Child {
            pid,
            exited: exited.clone(),
        });
    }
    ChildWatch { exited }
}

impl Drop for ChildWatch {
    fn drop(&mut self) {
        CHILD.lock().unwrap_or_else(|e| e.into_inner()).take();
        let (done, cv) = &*self.exited;
        *done.lock().unwrap_or_else(|e| e.into_inner()) = true;
        cv.notify_all();
        // During an interrupt the signal thread ends the process: this thread must not go on to
        // report the child's failure as an error of its own.
        if INTERRUPTED.load(std::sync::atomic::Ordering::SeqCst) {
            loop {
                std::thread::park();
            }
        }
    }
}

/// On an interrupt: asks the watched child to stop (SIGTERM), waits until it has been reaped
/// (at most [`CHILD_GRACE`]), then kills it if it is still there.
fn stop_child() {
    INTERRUPTED.store(true, std::sync::atomic::Ordering::SeqCst);
    let child = CHILD.lock().unwrap_or_else(|e| e.into_inner()).take();
    let Some(Child { pid, exited }) = child else {
        return;
    };
    use rustix::process::{kill_process, Signal};
    let _ = kill_process(pid, Signal::TERM);
    let (done, cv) = &*exited;
    let guard = done.lock().unwrap_or_else(|e| e.into_inner());
    let (guard, timeout) = cv
        .wait_timeout_while(guard, CHILD_GRACE, |d| !*d)
        .unwrap_or_else(|e| e.into_inner());
    drop(guard);
    if timeout.timed_out() {
        let _ = kill_process(pid, Signal::KILL);
    }
}

/// The outputs of one command: checked before the work, written together after it.
pub struct Plan {
    force: bool,
    inputs: Vec<PathBuf>,
    outputs: Vec<PathBuf>,
    /// Folders this command created, parents first, with their interrupt registrations.
    created: Vec<(PathBuf, DirGuard)>,
    committed: bool,
}

impl Plan {
    /// A plan that replaces existing results only if `force`.
    pub fn new(force: bool) -> Plan {
        Plan {
            force,
            inputs: Vec::new(),
            outputs: Vec::new(),
            created: Vec::new(),
            committed: false,
        }
    }

    /// Records an input file or folder of the command: no output may be it.
    pub fn input(&mut self, path: &Path) -> &mut Plan {
        self.inputs.push(path.to_path_buf());
        self
    }

    /// Plans the output file `path`, taken as given: checks that it is not an input, not a
    /// folder, and replaced only with `--force`; creates its folder if missing and checks that it
    /// can be written there. Returns the path (for the messages).
    pub fn file(&mut self, path: &Path) -> Result<PathBuf> {
        let shown = path.display();
        if path.as_os_str().is_empty() {
            bail!("the output name is empty");
        }
        if ends_with_separator(path) || path.file_name().is_none() {
            bail!("{shown}: is a folder name; give a file name");
        }
        if self.outputs.iter().any(|o| o == path) {
            bail!("{shown}: named twice as an output");
        }
        match std::fs::metadata(path) {
            Ok(meta) => {
                if let Some(input) = self.same_as_input(path) {
                    bail!(
                        "{shown}: is also an input of this command ({}); choose another output",
                        input.display()
                    );
                }
                // A file inside an input folder (a model's) is part of that input.
                if let Some(input) = self.inputs.iter().find(|i| i.is_dir() && inside(path, i)) {
                    bail!(
                        "{shown}: is inside {}, an input of this command; choose another output",
                        input.display()
                    );
                }
                if meta.is_dir() {
                    bail!("{shown}: is a folder; give a file name");
                }
                if !meta.is_file() {
                    bail!("{shown}: exists and is not a regular file");
                }
                if !self.force {
                    bail!("{shown}: exists (pass --force to replace it)");
                }
            }
            // Missing, or a file where a folder should be (said below).
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::NotFound | std::io::ErrorKind::NotADirectory
                ) => {}
            Err(e) => return Err(e).with_context(|| format!("{shown}: cannot check the output")),
        }
        let dir = parent_dir(path);
        self.ensure_folder(&dir)?;
        probe_writable(&dir)?;
        self.outputs.push(path.to_path_buf());
        Ok(path.to_path_buf())
    }

    /// Plans an output folder that the command fills with files of its own naming: creates it if
    /// missing and checks that it can be written. The files in it are then planned with
    /// [`Plan::file`].
    pub fn folder(&mut self, dir: &Path) -> Result<()> {
        if let Some(input) = self.same_as_input(dir) {
            bail!(
                "{}: is also an input of this command ({}); choose another output",
                dir.display(),
                input.display()
            );
        }
        self.ensure_folder(dir)?;
        probe_writable(dir)
    }

    /// Plans an output folder that the command writes whole (`train`'s model, `eval`'s report) and
    /// that replaces an existing folder only with `--force` and only if that folder is a `kind`
    /// folder holding no input of the command: a folder name, not an existing file, nothing
    /// else at that name. Creates its missing parents (removed again on failure) and the hidden
    /// working folder beside it.
    pub fn whole_folder(&mut self, dir: &Path, kind: FolderKind) -> Result<FolderOutput> {
        let shown = dir.display();
        let what = kind.what();
        if dir.as_os_str().is_empty() {
            bail!("the output name is empty");
        }
        let name = match dir.file_name() {
            Some(n) if !matches!(n.to_str(), Some(".") | Some("..")) => {
                n.to_string_lossy().into_owned()
            }
            _ => bail!("{shown}: not a folder name for the {what}"),
        };
        if let Some(input) = self.same_as_input(dir) {
            bail!(
                "{shown}: is also an input of this command ({}); choose another output",
                input.display()
            );
        }
        self.check_replaceable_folder(dir, kind)?;
        let parent = parent_dir(dir);
        self.ensure_folder(&parent)?;
        probe_writable(&parent)?;
        let scratch = parent.join(format!(
            ".{name}.nenv-{}-{}",
            kind.writer(),
            std::process::id()
        ));
        // Registered before it exists (see `ensure_folder`).
        let guard = nenv_core::io::remove_on_interrupt(&scratch, DirCleanup::Tree);
        let staged = scratch.join("new");
        std::fs::create_dir(&scratch)
            .and_then(|()| std::fs::create_dir(&staged))
            .map_err(nenv_core::io::plain_os_error)
            .with_context(|| format!("{}: cannot create a working folder", scratch.display()))?;
        self.outputs.push(dir.to_path_buf());
        Ok(FolderOutput {
            dest: dir.to_path_buf(),
            kind,
            scratch,
            staged,
            _interrupt: guard,
        })
    }

    /// Moves a finished output folder into place: the checks of [`Plan::whole_folder`] again (the
    /// destination may have changed meanwhile), then the old folder is moved aside, the new one
    /// renamed into place, and the old one removed. Afterwards the created folders are kept.
    pub fn publish(&mut self, folder: FolderOutput) -> Result<()> {
        let dest = folder.dest.clone();
        self.check_replaceable_folder(&dest, folder.kind)
            .map_err(|e| e.context(format!("{}: changed while the command ran", dest.display())))?;
        let aside = folder.scratch.join("replaced");
        nenv_core::io::publish_dir(&folder.staged, &dest, &aside, self.force).map_err(|e| {
            if e.to_string().contains("exists already") {
                anyhow::anyhow!(
                    "{}: was filled while the command ran (pass --force to replace it)",
                    dest.display()
                )
            } else {
                anyhow::Error::from(e).context(format!(
                    "{}: cannot move the {} into place",
                    dest.display(),
                    folder.kind.what()
                ))
            }
        })?;
        drop(folder);
        self.committed = true;
        Ok(())
    }

    /// The checks on an existing folder at `dir` before it is replaced by a `kind` folder.
    fn check_replaceable_folder(&self, dir: &Path, kind: FolderKind) -> Result<()> {
        let shown = dir.display();
        let what = kind.what();
        let meta = match std::fs::symlink_metadata(dir) {
            Ok(m) => m,
            // Missing, or a file where a folder should be (said when the folders are made).
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::NotFound | std::io::ErrorKind::NotADirectory
                ) =>
            {
                return Ok(())
            }
            Err(e) => return Err(e).with_context(|| format!("{shown}: cannot check the output")),
        };
        if !meta.is_dir() {
            bail!("{shown}: exists and is not a folder; give a new folder name for the {what}");
        }
        let nonempty = std::fs::read_dir(dir)
            .with_context(|| format!("{shown}: cannot read the folder"))?
            .next()
            .is_some();
        if !nonempty {
            return Ok(());
        }
        if !self.force {
            bail!("{shown}: exists and is not empty (pass --force to replace it)");
        }
        let marker = kind.marker();
        if !dir.join(marker).is_file() {
            bail!(
                "{shown}: is not a {what} (it has no {marker}); --force replaces only a {what} \
                 that `nenv {}` wrote: choose another output",
                kind.writer()
            );
        }
        if let Some(i) = self.inputs.iter().find(|i| inside(i, dir)) {
            bail!(
                "{}: is inside the {what} {shown}, which --force would replace; choose another output",
                i.display()
            );
        }
        Ok(())
    }

    /// Checks that the folder of `path` has room for `bytes` more (when the size is known).
    pub fn need_bytes(&self, path: &Path, bytes: u64) -> Result<()> {
        let dir = parent_dir(path);
        let Ok(st) = rustix::fs::statvfs(&dir) else {
            return Ok(());
        };
        let free = st.f_bavail.saturating_mul(st.f_frsize);
        if bytes > free {
            bail!(
                "{}: the output needs {} and {} has only {} free",
                path.display(),
                human_bytes(bytes),
                dir.display(),
                human_bytes(free)
            );
        }
        Ok(())
    }

    /// Moves the staged outputs into place together (replacing existing files only with
    /// `--force`); afterwards the created folders are kept.
    pub fn commit(&mut self, staged: Vec<Staged>) -> Result<()> {
        nenv_core::io::commit(staged, self.force).map_err(|e| {
            if !self.force && e.to_string().contains("exists already") {
                anyhow::anyhow!("{e} (pass --force to replace it)")
            } else {
                e.into()
            }
        })?;
        self.committed = true;
        Ok(())
    }

    /// The input that `path` (an existing file or folder) is the same file as (hard and
    /// symbolic links included).
    fn same_as_input(&self, path: &Path) -> Option<&Path> {
        use std::os::unix::fs::MetadataExt;
        let out = std::fs::metadata(path).ok()?;
        self.inputs.iter().map(PathBuf::as_path).find(|input| {
            std::fs::metadata(input).is_ok_and(|i| (i.dev(), i.ino()) == (out.dev(), out.ino()))
        })
    }

    /// Creates `dir` and its missing parents, recording each for removal on failure.
    fn ensure_folder(&mut self, dir: &Path) -> Result<()> {
        let mut missing = Vec::new();
        let mut d = dir;
        loop {
            match std::fs::metadata(d) {
                Ok(m) if m.is_dir() => break,
                Ok(_) => bail!("{}: is not a folder", d.display()),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => missing.push(d),
                Err(e) => return Err(e).with_context(|| format!("{}: cannot open", d.display())),
            }
            match d.parent() {
                Some(p) if !p.as_os_str().is_empty() => d = p,
                _ => break,
            }
        }
        for d in missing.into_iter().rev() {
            // Registered for removal on a signal before it exists: a signal that arrives right
            // after the folder is made must find it registered (removing a folder that is not
            // there yet, or is not empty, does nothing).
            let guard = nenv_core::io::remove_on_interrupt(d, DirCleanup::IfEmpty);
            match std::fs::create_dir(d) {
                Ok(()) => self.created.push((d.to_path_buf(), guard)),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && d.is_dir() => {}
                Err(e) => {
                    return Err(e)
                        .with_context(|| format!("{}: cannot create the folder", d.display()))
                }
            }
        }
        Ok(())
    }
}

impl Drop for Plan {
    fn drop(&mut self) {
        if !self.committed {
            for (d, _) in self.created.iter().rev() {
                let _ = std::fs::remove_dir(d);
            }
        }
    }
}

/// The folder a file is written in (`.` for a bare name).
pub fn parent_dir(path: &Path) -> PathBuf {
    nenv_core::io::parent_dir(path).to_path_buf()
}

/// An absolute, resolved form of `path` (of its parent when it does not exist yet).
fn resolved(path: &Path) -> PathBuf {
    if let Ok(p) = std::fs::canonicalize(path) {
        return p;
    }
    match (path.file_name(), std::fs::canonicalize(parent_dir(path))) {
        (Some(name), Ok(parent)) => parent.join(name),
        _ => std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf()),
    }
}

/// Whether `path` is `dir` or lies inside it (after resolving links and `..`).
pub fn inside(path: &Path, dir: &Path) -> bool {
    resolved(path).starts_with(resolved(dir))
}

/// `path` relative to `dir`, when it lies inside it.
pub fn relative_to(path: &Path, dir: &Path) -> Option<PathBuf> {
    resolved(path)
        .strip_prefix(resolved(dir))
        .ok()
        .map(Path::to_path_buf)
}

/// Whether the path, as typed, ends with a `/` (a folder name).
pub fn ends_with_separator(path: &Path) -> bool {
    path.as_os_str()
        .as_encoded_bytes()
        .last()
        .is_some_and(|&b| std::path::is_separator(b as char))
}

/// Creates and removes a temporary file in `dir`: the real test of whether outputs can go there.
fn probe_writable(dir: &Path) -> Result<()> {
    nenv_core::io::probe_writable(dir)
        .map_err(nenv_core::io::plain_os_error)
        .with_context(|| format!("{}: cannot write in this folder", dir.display()))
}

/// `path` with `ext` appended after a dot (never replacing what follows an earlier dot).
pub fn with_appended_extension(path: &Path, ext: &str) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".");
    s.push(ext);
    PathBuf::from(s)
}

fn human_bytes(b: u64) -> String {
    const GIB: f64 = (1u64 << 30) as f64;
    const MIB: f64 = (1u64 << 20) as f64;
    if b as f64 >= GIB {
        format!("{:.1} GiB", b as f64 / GIB)
    } else {
        format!("{:.1} MiB", b as f64 / MIB)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extensions_are_appended_after_every_dot() {
        assert_eq!(
            with_appended_extension(Path::new("out/run.1"), "exr"),
            PathBuf::from("out/run.1.exr")
        );
        assert!(ends_with_separator(Path::new("out/")));
        assert!(!ends_with_separator(Path::new("out")));
        assert_eq!(human_bytes(3 << 30), "3.0 GiB");
    }

    #[test]
    fn a_failed_plan_removes_the_folders_it_created() {
        let tmp = tempfile::tempdir().unwrap();
        let deep = tmp.path().join("a/b/c.npy");
        {
            let mut plan = Plan::new(false);
            plan.file(&deep).unwrap();
            assert!(tmp.path().join("a/b").is_dir());
        }
        assert!(!tmp.path().join("a").exists());
        // An existing file is refused without force, accepted with it; an input never.
        let f = tmp.path().join("x.npy");
        std::fs::write(&f, b"x").unwrap();
        let e = Plan::new(false).file(&f).unwrap_err().to_string();
        assert!(e.contains("--force"), "{e}");
        Plan::new(true).file(&f).unwrap();
        let e = Plan::new(true).input(&f).file(&f).unwrap_err().to_string();
        assert!(e.contains("also an input"), "{e}");
        assert_eq!(std::fs::read(&f).unwrap(), b"x");
    }
}
