//! How a batch is spread over the cores: in chunks, on rayon's threads (as the renderer spreads
//! its tiles), with the interpreter's lock released by the callers.
//!
//! `nenv.set_threads(n)` chooses the number of threads (0: every core, rayon's global pool; 1: the
//! calling thread only). A chunk is [`NEURAL_CHUNK`] points for the neural methods (the batches of
//! `nenv sample` and `nenv pdf`, so that a model sees the very batches the command line gives it)
//! and otherwise a share of the batch between [`MIN_CHUNK`] and [`NEURAL_CHUNK`]: the tabular
//! methods give the same bits whatever the batch (their tests check it).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// Chunk size of the neural methods (the command line's batch).
pub const NEURAL_CHUNK: usize = 1 << 16;
/// The smallest chunk of the other methods.
pub const MIN_CHUNK: usize = 1 << 12;

static THREADS: AtomicUsize = AtomicUsize::new(0);
static POOL: Mutex<Option<(usize, Arc<rayon::ThreadPool>)>> = Mutex::new(None);

/// The setting of `nenv.set_threads` (0: every core).
pub fn setting() -> usize {
    THREADS.load(Ordering::Relaxed)
}

/// Sets the number of threads (0: every core). Fails when the threads cannot be started.
pub fn set(n: usize) -> Result<(), String> {
    if n > 1 {
        pool(n)?;
    }
    THREADS.store(n, Ordering::Relaxed);
    Ok(())
}

/// The threads a batch runs on now.
pub fn count() -> usize {
    match setting() {
        0 => rayon::current_num_threads(),
        n => n,
    }
}

fn pool(n: usize) -> Result<Arc<rayon::ThreadPool>, String> {
    let mut slot = POOL.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((m, p)) = &*slot {
        if *m == n {
            return Ok(p.clone());
        }
    }
    let p = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(|e| format!("cannot start {n} worker threads: {e}"))?,
    );
    *slot = Some((n, p.clone()));
    Ok(p)
}

/// The chunk size for a batch of `n` points.
pub fn chunk(n: usize, neural: bool) -> usize {
    if neural {
        return NEURAL_CHUNK;
    }
    let share = n.div_ceil(4 * count().max(1));
    share.clamp(MIN_CHUNK, NEURAL_CHUNK)
}

/// Whether a batch of `n` items in chunks of `size` runs on the pool (more than one thread and
/// more than one chunk) rather than on the calling thread.
pub fn parallel(n: usize, size: usize) -> bool {
    setting() != 1 && n > size
}

/// Runs `f` where the parallel iterators inside it use the chosen threads: rayon's global pool
/// (every core) or the pool of `nenv.set_threads(n)`.
pub fn run<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    match setting() {
        0 | 1 => f(),
        n => match pool(n) {
            Ok(p) => p.install(f),
            // The pool started when the setting was made; should it fail now, use the global one.
            Err(_) => f(),
        },
    }
}
