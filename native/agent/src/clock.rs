//! Clocks, as `phalanx/shell/clock.py`: the realtime ticker on the shared epoch (tick k is due at
//! epoch + k·dt, wall clock), the process's own load (deadline misses and CPU per tick over a
//! 0.5 s window, the overrun alarm) and latency samples with p50/p99.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

pub const LOAD_WINDOW_S: f64 = 0.5;
/// the first second of ticking is not judged (the first messages on fresh routes are slow)
pub const WARMUP_S: f64 = 1.0;
pub const OVERRUN_MISS_RATIO: f64 = 0.05;
/// no sleep is longer than this, so a stop request is seen within it
const SLEEP_SLICE_S: f64 = 0.05;

/// Unix seconds (Python's `time.time()`).
pub fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Unix nanoseconds (`time.time_ns()`: a message's receive time).
pub fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// CPU seconds of the whole process, every thread (`time.process_time()`).
pub fn process_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec we own; CLOCK_PROCESS_CPUTIME_ID exists on Linux
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Sleep until unix time `target` or until `stop` is set (checked every 50 ms at most).
pub fn sleep_until(target: f64, stop: &AtomicBool) {
    loop {
        let left = target - now();
        if left <= 0.0 || stop.load(Ordering::Relaxed) {
            return;
        }
        std::thread::sleep(Duration::from_secs_f64(left.min(SLEEP_SLICE_S)));
    }
}

/// Realtime ticks on the wall clock.
pub struct Ticker {
    pub epoch: f64,
    pub dt: f64,
    pub load: Load,
}

impl Ticker {
    pub fn new(epoch: f64, dt: f64) -> Self {
        Ticker {
            epoch,
            dt,
            load: Load::new(dt, LOAD_WINDOW_S),
        }
    }

    pub fn current(&self) -> i64 {
        (((now() - self.epoch) / self.dt).floor() as i64).max(0)
    }

    pub fn due(&self, k: i64) -> f64 {
        self.epoch + k as f64 * self.dt
    }

    /// Tick k's work is done; true when it missed its deadline (the start of tick k + 1).
    pub fn finished(&mut self, k: i64) -> bool {
        let missed = now() > self.due(k + 1);
        self.load.tick(missed);
        missed
    }
}

/// A process's load over the last window (and in total).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoadReport {
    pub ticks: u64,
    pub misses: u64,
    pub window_ticks: i64,
    pub window_misses: i64,
    pub cpu_per_tick_ms: f64,
    pub overrun: bool,
}

impl LoadReport {
    pub fn window_miss_ratio(&self) -> f64 {
        if self.window_ticks > 0 {
            self.window_misses as f64 / self.window_ticks as f64
        } else {
            0.0
        }
    }
}

/// Deadline misses and CPU time per tick over a sliding window.
pub struct Load {
    pub dt: f64,
    window_s: f64,
    pub ticks: u64,
    pub misses: u64,
    events: VecDeque<(f64, i64, i64)>,
    n: i64,
    miss: i64,
    /// ticks actually computed (skipped ones are not)
    pub worked: u64,
    cpu: Option<(f64, u64)>,
    cpu_per_tick_ms: f64,
    last_overrun: bool,
    t0: Option<f64>,
}

impl Load {
    pub fn new(dt: f64, window_s: f64) -> Self {
        Load {
            dt,
            window_s,
            ticks: 0,
            misses: 0,
            events: VecDeque::new(),
            n: 0,
            miss: 0,
            worked: 0,
            cpu: None,
            cpu_per_tick_ms: f64::NAN,
            last_overrun: false,
            t0: None,
        }
    }

    pub fn tick(&mut self, missed: bool) {
        self.worked += 1;
        self.add(1, missed as i64, now());
    }

    /// n missed ticks computed late, without waiting (they cost CPU: counted as worked).
    pub fn caught_up(&mut self, n: i64) {
        self.worked += n as u64;
        self.add(n, n, now());
    }

    /// n ticks never worked on in time (the process was behind): each a miss.
    pub fn skipped(&mut self, n: i64) {
        self.add(n, n, now());
    }

    fn add(&mut self, n: i64, miss: i64, at: f64) {
        self.ticks += n as u64;
        self.misses += miss as u64;
        self.t0.get_or_insert(at);
        self.events.push_back((at, n, miss));
        self.n += n;
        self.miss += miss;
        self.trim(at);
    }

    fn trim(&mut self, at: f64) {
        let cut = at - self.window_s;
        while let Some(&(t, n, miss)) = self.events.front() {
            if t >= cut {
                break;
            }
            self.events.pop_front();
            self.n -= n;
            self.miss -= miss;
        }
    }

    fn overrun_at(&self, at: f64) -> bool {
        match self.t0 {
            Some(t0) if at - t0 >= WARMUP_S => {
                self.n >= 5 && self.miss as f64 > f64::max(1.0, OVERRUN_MISS_RATIO * self.n as f64)
            }
            _ => false,
        }
    }

    /// More than 5 % of the ticks of the last window, and more than one, missed (after the
    /// first second).
    pub fn overrun(&self) -> bool {
        self.overrun_at(now())
    }

    /// The load now; CPU per computed tick (all threads) averaged since the previous report.
    pub fn report(&mut self) -> LoadReport {
        let at = now();
        self.trim(at);
        let cpu_s = process_cpu_s();
        if let Some((c0, k0)) = self.cpu {
            if self.worked > k0 {
                self.cpu_per_tick_ms = (cpu_s - c0) / (self.worked - k0) as f64 * 1e3;
            }
        }
        self.cpu = Some((cpu_s, self.worked));
        LoadReport {
            ticks: self.ticks,
            misses: self.misses,
            window_ticks: self.n,
            window_misses: self.miss,
            cpu_per_tick_ms: self.cpu_per_tick_ms,
            overrun: self.overrun_at(at),
        }
    }

    /// True once each time the overrun state flips (publish the status at once then).
    pub fn changed(&mut self) -> bool {
        let now = self.overrun();
        let flipped = now != self.last_overrun;
        self.last_overrun = now;
        flipped
    }
}

/// A bounded sample of latencies (seconds) with p50/p99 in milliseconds.
pub struct Latency {
    values: VecDeque<f64>,
    size: usize,
}

impl Default for Latency {
    fn default() -> Self {
        Latency {
            values: VecDeque::new(),
            size: 20000,
        }
    }
}

impl Latency {
    pub fn add(&mut self, seconds: f64) {
        if self.values.len() == self.size {
            self.values.pop_front();
        }
        self.values.push_back(seconds);
    }

    /// `{name}_p50_ms`, `{name}_p99_ms` (numpy's linear percentile); nothing when empty.
    pub fn stats(&self, name: &str) -> Vec<(String, f64)> {
        if self.values.is_empty() {
            return Vec::new();
        }
        // by selection, O(n): a full sort of 20000 samples, three times a second, was a tenth
        // of the agent's own CPU at 100 Hz
        let mut a: Vec<f64> = self.values.iter().copied().collect();
        vec![
            (format!("{name}_p50_ms"), percentile(&mut a, 50.0) * 1e3),
            (format!("{name}_p99_ms"), percentile(&mut a, 99.0) * 1e3),
        ]
    }
}

/// numpy's default (linear) percentile of `values` (reordered, not sorted).
pub fn percentile(values: &mut [f64], q: f64) -> f64 {
    let n = values.len();
    let pos = q / 100.0 * (n - 1) as f64;
    let lo = pos.floor() as usize;
    let f = pos - lo as f64;
    let (_, x, right) = values.select_nth_unstable_by(lo, f64::total_cmp);
    let x = *x;
    if f == 0.0 || right.is_empty() {
        return x;
    }
    let next = right.iter().copied().fold(f64::INFINITY, f64::min);
    x + (next - x) * f
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_as_numpy() {
        // np.percentile([1, 2, 3, 4], [50, 99]) = [2.5, 3.97]
        let mut a = [4.0, 1.0, 3.0, 2.0];
        assert_eq!(percentile(&mut a, 50.0), 2.5);
        assert!((percentile(&mut a, 99.0) - 3.97).abs() < 1e-12);
        assert_eq!(percentile(&mut [7.0], 99.0), 7.0);
        let mut b: Vec<f64> = (0..1001).rev().map(f64::from).collect();
        assert_eq!(
            (percentile(&mut b, 50.0), percentile(&mut b, 99.0)),
            (500.0, 990.0)
        );
        let mut l = Latency::default();
        assert!(l.stats("x").is_empty());
        l.add(0.001);
        l.add(0.003);
        let s = l.stats("neighbour");
        assert_eq!(s[0].0, "neighbour_p50_ms");
        assert!((s[0].1 - 2.0).abs() < 1e-12);
    }

    #[test]
    fn the_overrun_alarm_as_clock_py() {
        let mut l = Load::new(0.01, LOAD_WINDOW_S);
        let t0 = 1000.0;
        for i in 0..20 {
            l.add(1, (i % 4 == 0) as i64, t0 + 0.01 * i as f64); // 25 % misses, in the warm-up
        }
        assert!(!l.overrun_at(t0 + 0.2), "not judged in the first second");
        for i in 0..40 {
            l.add(1, (i % 4 == 0) as i64, t0 + 1.0 + 0.01 * i as f64);
        }
        assert!(l.overrun_at(t0 + 1.4));
        let mut l = Load::new(0.01, LOAD_WINDOW_S);
        for i in 0..200 {
            l.add(1, (i == 150) as i64, t0 + 0.01 * i as f64); // one late tick is not an overrun
        }
        assert!(!l.overrun_at(t0 + 2.0));
        assert_eq!((l.ticks, l.misses), (200, 1));
    }

    #[test]
    fn process_cpu_advances() {
        let a = process_cpu_s();
        let mut x = 0u64;
        for i in 0..2_000_000u64 {
            x = x.wrapping_mul(31).wrapping_add(i);
        }
        assert!(x != 1);
        assert!(process_cpu_s() > a);
    }
}
