//! A criterion measurement of CPU time: the calling thread's ([`CpuTime::THREAD`],
//! `CLOCK_THREAD_CPUTIME_ID`: only meaningful for work done on the calling thread) or the
//! process's ([`CpuTime::PROCESS`], `CLOCK_PROCESS_CPUTIME_ID`: also counts worker threads),
//! read by the one clock of `nenv_core::timing`.
//!
//! On a shared machine, wall-clock time of a benchmark includes the time it waited for a core;
//! its CPU time does not. (Cache and memory-bandwidth contention still show.)

use criterion::measurement::{Measurement, ValueFormatter};
use criterion::Throughput;
use nenv_core::timing::{cpu_time, CpuClock};
use std::time::Duration;

pub struct CpuTime(CpuClock);

// Each bench file that includes this module uses one of the two.
#[allow(dead_code)]
impl CpuTime {
    pub const THREAD: CpuTime = CpuTime(CpuClock::Thread);
    pub const PROCESS: CpuTime = CpuTime(CpuClock::Process);
}

fn now(clock: CpuClock) -> Duration {
    cpu_time(clock)
}

impl Measurement for CpuTime {
    type Intermediate = Duration;
    type Value = Duration;

    fn start(&self) -> Duration {
        now(self.0)
    }
    fn end(&self, start: Duration) -> Duration {
        now(self.0).saturating_sub(start)
    }
    fn add(&self, a: &Duration, b: &Duration) -> Duration {
        *a + *b
    }
    fn zero(&self) -> Duration {
        Duration::ZERO
    }
    fn to_f64(&self, v: &Duration) -> f64 {
        v.as_nanos() as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &CpuFormatter
    }
}

struct CpuFormatter;

impl ValueFormatter for CpuFormatter {
    fn scale_values(&self, typical_ns: f64, values: &mut [f64]) -> &'static str {
        let (factor, unit) = match typical_ns {
            t if t < 1e3 => (1.0, "ns cpu"),
            t if t < 1e6 => (1e-3, "µs cpu"),
            t if t < 1e9 => (1e-6, "ms cpu"),
            _ => (1e-9, "s cpu"),
        };
        values.iter_mut().for_each(|v| *v *= factor);
        unit
    }

    fn scale_throughputs(
        &self,
        typical_ns: f64,
        t: &Throughput,
        values: &mut [f64],
    ) -> &'static str {
        let n = match *t {
            Throughput::Bytes(n) | Throughput::BytesDecimal(n) | Throughput::Elements(n) => {
                n as f64
            }
        };
        let per_s = n * 1e9 / typical_ns;
        let (div, unit) = if per_s < 1e3 {
            (1.0, "elem/cpu-s")
        } else if per_s < 1e6 {
            (1e3, "Kelem/cpu-s")
        } else {
            (1e6, "Melem/cpu-s")
        };
        values.iter_mut().for_each(|v| *v = n * 1e9 / *v / div);
        unit
    }

    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns"
    }
}
