//! The one throughput meter behind every "M/s" nenv prints (`nenv bench`, `nenv eval`), and the
//! one CPU-time clock.
//!
//! The rule ([`Meter`]): one untimed warm-up call, then [`Meter::ROUNDS`] rounds; in each round
//! the call is repeated until at least [`Meter::min_round_s`] of the calling thread's CPU time
//! has passed (at least once); the round's rate is elements per second of thread CPU time, and
//! the best round counts (the least disturbed by other work on the machine).
//!
//! Thread CPU time (`CLOCK_THREAD_CPUTIME_ID`) leaves out the time a thread waits for a core, which
//! is most of what other work sharing the machine adds to wall-clock time (cache and memory
//! contention still show). The wall-clock rate of the same rounds is reported beside it.

use std::time::{Duration, Instant};

/// Which CPU-time clock [`cpu_time`] reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CpuClock {
    /// The calling thread's CPU time: only the work done on that thread.
    Thread,
    /// The process's CPU time: every thread's work, worker threads included.
    Process,
}

/// CPU time consumed so far by the calling thread or by the process (a monotonic count from an
/// unspecified start: only differences mean something).
pub fn cpu_time(clock: CpuClock) -> Duration {
    use rustix::time::{clock_gettime, ClockId};
    let id = match clock {
        CpuClock::Thread => ClockId::ThreadCPUTime,
        CpuClock::Process => ClockId::ProcessCPUTime,
    };
    let t = clock_gettime(id);
    // Both clocks count up from zero: never negative.
    Duration::new(
        u64::try_from(t.tv_sec).unwrap_or(0),
        u32::try_from(t.tv_nsec).unwrap_or(0),
    )
}

/// The calling thread's CPU time ([`CpuClock::Thread`]).
pub fn thread_cpu_time() -> Duration {
    cpu_time(CpuClock::Thread)
}

/// How a throughput is measured: see the module documentation for the rule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Meter {
    /// Seconds of thread CPU time a round lasts at the least.
    pub min_round_s: f64,
}

/// A measured rate, in elements per second on each thread.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rate {
    /// Per second of thread CPU time (the best round).
    pub per_cpu_s: f64,
    /// Per second of wall-clock time, divided by the number of threads (the best round by this
    /// measure).
    pub per_wall_s: f64,
}

impl Default for Meter {
    fn default() -> Meter {
        Meter {
            min_round_s: Meter::DEFAULT_ROUND_S,
        }
    }
}

impl Meter {
    /// Timed rounds per figure; the best counts.
    pub const ROUNDS: usize = 5;
    /// The default least length of a round, seconds of thread CPU time.
    pub const DEFAULT_ROUND_S: f64 = 0.06;

    /// A meter whose [`Meter::ROUNDS`] rounds take `total_s` seconds of thread CPU time together
    /// (at the least; not below one call per round).
    pub fn with_total_s(total_s: f64) -> Meter {
        Meter {
            min_round_s: (total_s / Meter::ROUNDS as f64).max(0.0),
        }
    }

    /// The rule in words, for the outputs that print a rate.
    pub fn rule(&self) -> String {
        format!(
            "thread CPU time, best of {} rounds of at least {} s each, after a warm-up call",
            Meter::ROUNDS,
            self.min_round_s
        )
    }

    /// The rate of `call(thread)`, which handles `elements` elements each time, run on `threads`
    /// threads at once (each through its own rounds). With one thread, the calls run on the
    /// calling thread (inside whatever thread pool it belongs to); with more, on scoped threads
    /// started for each round. The first error stops the measurement and is returned.
    pub fn measure<E: Send>(
        &self,
        threads: usize,
        elements: usize,
        call: &(dyn Fn(usize) -> Result<(), E> + Sync),
    ) -> Result<Rate, E> {
        let threads = threads.max(1);
        let min_round = Duration::from_secs_f64(self.min_round_s.max(0.0));
        // One round on one thread: (calls, thread CPU seconds).
        let round = |k: usize, warm_up: bool| -> Result<(u64, f64), E> {
            if warm_up {
                call(k)?;
                return Ok((0, 0.0));
            }
            let start = thread_cpu_time();
            let mut calls = 0u64;
            loop {
                call(k)?;
                calls += 1;
                let spent = thread_cpu_time().saturating_sub(start);
                if spent >= min_round {
                    return Ok((calls, spent.as_secs_f64()));
                }
            }
        };
        let all = |warm_up: bool| -> Result<Vec<(u64, f64)>, E> {
            if threads == 1 {
                return Ok(vec![round(0, warm_up)?]);
            }
            let round = &round;
            std::thread::scope(|s| {
                let handles: Vec<_> = (0..threads)
                    .map(|k| s.spawn(move || round(k, warm_up)))
                    .collect();
                handles
                    .into_iter()
                    .map(|h| match h.join() {
                        Ok(r) => r,
                        Err(panic) => std::panic::resume_unwind(panic),
                    })
                    .collect()
            })
        };
        all(true)?;
        let (mut best_cpu, mut best_wall) = (0.0f64, 0.0f64);
        for _ in 0..Meter::ROUNDS {
            let t = Instant::now();
            let per_thread = all(false)?;
            let wall = t.elapsed().as_secs_f64();
            let done: f64 =
                per_thread.iter().map(|&(c, _)| c as f64).sum::<f64>() * elements as f64;
            // A clock too coarse for one call reads 0 s: counted as its resolution, 1 ns.
            let cpu: f64 = per_thread.iter().map(|&(_, s)| s).sum::<f64>().max(1e-9);
            best_cpu = best_cpu.max(done / cpu);
            best_wall = best_wall.max(done / wall.max(1e-9) / threads as f64);
        }
        Ok(Rate {
            per_cpu_s: best_cpu,
            per_wall_s: best_wall,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Busy work the optimizer keeps: `n` rounds of an xorshift.
    fn spin(n: u64) -> u64 {
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..n {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
        }
        std::hint::black_box(x)
    }

    #[test]
    fn thread_cpu_time_counts_work_not_sleep() {
        let c = thread_cpu_time();
        std::thread::sleep(Duration::from_millis(30));
        let slept = thread_cpu_time() - c;
        let c = thread_cpu_time();
        let t = Instant::now();
        while t.elapsed() < Duration::from_millis(30) {
            spin(1000);
        }
        let worked = thread_cpu_time() - c;
        assert!(slept < Duration::from_millis(10), "{slept:?}");
        assert!(worked > Duration::from_millis(5), "{worked:?}");
        assert!(cpu_time(CpuClock::Process) >= worked);
    }

    #[test]
    fn rounds_last_at_least_their_time_and_rates_are_per_thread() {
        let calls = std::sync::atomic::AtomicU64::new(0);
        let meter = Meter { min_round_s: 0.01 };
        let work = |_k: usize| -> Result<(), ()> {
            calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            spin(20_000);
            Ok(())
        };
        let one = meter.measure(1, 1000, &work).unwrap();
        assert!(one.per_cpu_s.is_finite() && one.per_cpu_s > 0.0);
        assert!(one.per_wall_s.is_finite() && one.per_wall_s > 0.0);
        // A warm-up call, then rounds of at least 10 ms each: far more than one call a round.
        let n = calls.swap(0, std::sync::atomic::Ordering::Relaxed);
        assert!(n > 1 + Meter::ROUNDS as u64, "{n} calls");
        // Per thread: two threads each doing the same work report a rate of the same order.
        let two = meter.measure(2, 1000, &work).unwrap();
        let ratio = two.per_cpu_s / one.per_cpu_s;
        assert!(ratio > 0.2 && ratio < 5.0, "{ratio}");
        assert!(meter.rule().contains("best of 5 rounds of at least 0.01 s"));
        assert_eq!(Meter::with_total_s(0.3), Meter::default());
    }

    #[test]
    fn errors_stop_the_measurement() {
        let meter = Meter { min_round_s: 0.0 };
        let calls = std::sync::atomic::AtomicU64::new(0);
        let failing = |_k: usize| -> Result<(), &'static str> {
            if calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed) == 2 {
                Err("broken")
            } else {
                Ok(())
            }
        };
        assert_eq!(meter.measure(1, 10, &failing), Err("broken"));
        assert_eq!(calls.load(std::sync::atomic::Ordering::Relaxed), 3);
        assert_eq!(meter.measure(3, 10, &|_| Err::<(), _>(7)), Err(7));
    }
}
