//! Timing helpers shared by the benchmarks: medians, batches of calls calibrated to a
//! duration, and the CPU time other processes took meanwhile.

use crate::error::{BenchError, Result};
use std::time::Instant;

/// The median of `v` (NaN when empty; the mean of the middle two for an even count).
pub fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// Calls per timed batch so one batch lasts about `min_seconds` (after one warm-up call).
pub fn calibrate(mut call: impl FnMut(), min_seconds: f64) -> usize {
    call();
    let mut n = 1usize;
    loop {
        let t0 = Instant::now();
        for _ in 0..n {
            call();
        }
        let dt = t0.elapsed().as_secs_f64();
        if dt >= min_seconds / 4.0 || n >= 1 << 20 {
            return ((n as f64 * min_seconds / dt.max(1e-9)).ceil() as usize).max(1);
        }
        n *= 2;
    }
}

/// The rates of `reps` (at least 1) timed batches of `calls` calls, each `work / seconds /
/// 1e9` (GFLOP/s for `work` in FLOPs per call).
pub fn batch_rates(mut call: impl FnMut(), calls: usize, reps: usize, work: f64) -> Vec<f64> {
    (0..reps.max(1))
        .map(|_| {
            let t0 = Instant::now();
            for _ in 0..calls {
                call();
            }
            work * calls as f64 / t0.elapsed().as_secs_f64() / 1e9
        })
        .collect()
}

/// `min_seconds` checked: finite and positive.
pub(crate) fn check_seconds(min_seconds: f64) -> Result<()> {
    if min_seconds.is_finite() && min_seconds > 0.0 {
        Ok(())
    } else {
        Err(BenchError::Option {
            name: "min_seconds",
            value: min_seconds.to_string(),
            why: "must be finite and > 0",
        })
    }
}

/// A pool of `threads` threads for the measurements that run on every thread at once.
pub(crate) fn thread_pool(threads: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|source| BenchError::Threads { threads, source })
}

/// Runs `f` and returns its result with the CPU time other processes took while it ran, in
/// cores: the busy time of the whole machine (`/proc/stat`) less this process's own
/// (`/proc/self/stat`), over the wall time; `None` where `/proc` cannot be read.
pub fn foreign_load<T>(f: impl FnOnce() -> T) -> (T, Option<f64>) {
    // Clock ticks per second: 100 on Linux unless configured otherwise.
    const TICK: f64 = 100.0;
    let (b0, o0) = (machine_busy(), own_busy());
    let t0 = Instant::now();
    let r = f();
    let wall = t0.elapsed().as_secs_f64();
    let load = match (b0, o0, machine_busy(), own_busy()) {
        (Some(b0), Some(o0), Some(b1), Some(o1)) if wall > 0.0 => {
            Some((((b1 - b0) - (o1 - o0)) / TICK / wall).max(0.0))
        }
        _ => None,
    };
    (r, load)
}

/// Busy clock ticks of the whole machine: user, nice, system, irq and softirq of `/proc/stat`.
fn machine_busy() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/stat").ok()?;
    let v: Vec<f64> = s
        .lines()
        .next()?
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    // user nice system (idle iowait) irq softirq
    Some(v.first()? + v.get(1)? + v.get(2)? + v.get(5)? + v.get(6)?)
}

/// This process's user and system clock ticks.
fn own_busy() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = s.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 (1-based) of the line, 12 and 13 after ')'.
    Some(f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians_batches_and_load() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
        let mut n = 0usize;
        let calls = calibrate(|| n += 1, 1e-3);
        assert!(calls >= 1 && n >= 2);
        let rates = batch_rates(|| std::hint::black_box(()), 10, 3, 1e9);
        assert_eq!(rates.len(), 3);
        assert!(rates.iter().all(|r| *r > 0.0));
        assert!(check_seconds(f64::NAN)
            .unwrap_err()
            .to_string()
            .contains("min_seconds"));
        let (v, load) = foreign_load(|| 7);
        assert_eq!(v, 7);
        if let Some(l) = load {
            assert!(l >= 0.0);
        }
    }
}
