//! Real-time utilities of the flight runtime: the monotonic clock, periodic loops on absolute
//! deadlines, their statistics, and the request for real-time scheduling (thesis 3.7.2).
//!
//! * [`now_ns`]: `CLOCK_MONOTONIC` in nanoseconds, the time base of every topic time stamp (all
//!   processes of a vehicle share it).
//! * [`PeriodicLoop`]: sleeps with `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` until the
//!   next deadline `start + k·T`, so the period does not drift with the body's run time (a
//!   relative sleep such as `Node::wait` does). A body that overruns its deadline is counted as a
//!   miss and the loop skips to the next deadline still in the future (it never runs a burst of
//!   late iterations to catch up).
//! * [`LoopStats`] / [`Histogram`]: period, jitter and wake-up latency percentiles from a
//!   fixed-size log-linear histogram (≈ 3 % resolution, no allocation after construction).
//! * [`try_realtime`]: SCHED_FIFO at a Table 3.14 priority ([`priority`]), `mlockall` and CPU
//!   pinning, each attempted and reported in a [`RealtimeReport`]; refusal (CI, containers, no
//!   `CAP_SYS_NICE`) is never fatal: the report says so and its flags go into the log metadata.

use core::fmt;
use core::time::Duration;

use nix::sys::mman::{MlockAllFlags, mlockall};
use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};

/// Real-time priorities (SCHED_FIFO, 1–99, higher runs first) of the vehicle's threads, in the
/// order of thesis Table 3.14. The controller is highest: without a control signal the vehicle
/// is lost.
pub mod priority {
    /// `threadController()`: position, attitude and altitude FMPC, 40 Hz (T_s = 0.025 s).
    pub const CONTROL: u8 = 60;
    /// `threadSensorFusion()`: IMU, Madgwick, EKF, 100 Hz (T_s = 0.01 s).
    pub const SENSOR_FUSION: u8 = 50;
    /// `threadPWMControl()`: writes the PWM command to the ESCs (event driven).
    pub const PWM: u8 = 40;
    /// `threadProcessComm()`: the pipes between the processes (here: iceoryx2 wake-ups).
    pub const PROCESS_COMM: u8 = 35;
    /// `threadUdpWrite()`: broadcasts our state and prediction (thesis: 0.01 s).
    pub const UDP_WRITE: u8 = 33;
    /// `threadUdpRead()`: receives position fixes and the peers' packets (event driven).
    pub const UDP_READ: u8 = 32;
    /// `threadKeyReading()`: operator input (here: the ground-station link).
    pub const OPERATOR: u8 = 31;

    /// Every priority with its thread name, highest first (Table 3.14).
    pub const TABLE_3_14: [(&str, u8); 7] = [
        ("control", CONTROL),
        ("sensor_fusion", SENSOR_FUSION),
        ("pwm", PWM),
        ("process_comm", PROCESS_COMM),
        ("udp_write", UDP_WRITE),
        ("udp_read", UDP_READ),
        ("operator", OPERATOR),
    ];
}

/// Nominal periods of the periodic loops (Table 3.14).
pub mod period {
    use core::time::Duration;

    /// The control loop, 40 Hz (3.2.7).
    pub const CONTROL: Duration = Duration::from_millis(25);
    /// The sensor-fusion loop, 100 Hz (3.4.4).
    pub const SENSOR_FUSION: Duration = Duration::from_millis(10);
    /// The UDP broadcast of our state (Table 3.14).
    pub const UDP_WRITE: Duration = Duration::from_millis(10);
}

const NS_PER_S: u64 = 1_000_000_000;

/// `CLOCK_MONOTONIC` now \[ns\] (the time base of every topic stamp). The clock cannot fail on
/// Linux; should it, 0 is returned rather than panicking on the flight path.
pub fn now_ns() -> u64 {
    clock_gettime(ClockId::CLOCK_MONOTONIC)
        .map(timespec_to_ns)
        .unwrap_or(0)
}

/// CPU time the calling thread has used \[ns\] (`CLOCK_THREAD_CPUTIME_ID`; 0 should the clock
/// fail): a task's cost, whether it runs as a process or as a thread.
pub fn thread_cpu_ns() -> u64 {
    clock_gettime(ClockId::CLOCK_THREAD_CPUTIME_ID)
        .map(timespec_to_ns)
        .unwrap_or(0)
}

/// The two clocks read at one instant: `CLOCK_MONOTONIC`, the time base of every topic stamp
/// on this machine, and `CLOCK_REALTIME`, the one the vehicles share. Each vehicle's monotonic
/// clock counts from its own boot; the system clocks are synchronised between the vehicles
/// and the positioning system (chrony/NTP or PTP, docs/link.md "Timestamps"), so every time
/// that crosses the network (`time_usec`) is UNIX time, converted at the comm task.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockPair {
    /// `CLOCK_MONOTONIC` \[ns\].
    pub monotonic_ns: u64,
    /// `CLOCK_REALTIME` \[ns since 1970-01-01 UTC\].
    pub unix_ns: u64,
}

impl ClockPair {
    /// Both clocks now (0 for a clock that fails, which Linux's do not).
    pub fn now() -> Self {
        let monotonic_ns = now_ns();
        let unix_ns = clock_gettime(ClockId::CLOCK_REALTIME)
            .map(timespec_to_ns)
            .unwrap_or(0);
        Self {
            monotonic_ns,
            unix_ns,
        }
    }

    /// The UNIX time of the monotonic instant `monotonic_ns` (saturating at 0 and `u64::MAX`).
    pub fn to_unix_ns(&self, monotonic_ns: u64) -> u64 {
        let t = self.unix_ns as i128 + (monotonic_ns as i128 - self.monotonic_ns as i128);
        t.clamp(0, u64::MAX as i128) as u64
    }

    /// The monotonic instant of the UNIX time `unix_ns`; none before this machine's boot.
    pub fn to_monotonic_ns(&self, unix_ns: u64) -> Option<u64> {
        let t = self.monotonic_ns as i128 + (unix_ns as i128 - self.unix_ns as i128);
        u64::try_from(t).ok()
    }
}

fn timespec_to_ns(t: TimeSpec) -> u64 {
    let s = u64::try_from(t.tv_sec()).unwrap_or(0);
    let n = u64::try_from(t.tv_nsec()).unwrap_or(0);
    s.saturating_mul(NS_PER_S).saturating_add(n)
}

fn ns_to_timespec(ns: u64) -> TimeSpec {
    TimeSpec::new((ns / NS_PER_S) as _, (ns % NS_PER_S) as _)
}

/// Sleeps until `CLOCK_MONOTONIC` reaches `deadline_ns` (absolute, `TIMER_ABSTIME`); an
/// interruption by a signal sleeps again towards the same deadline. Returns at once for a
/// deadline in the past.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = ns_to_timespec(deadline_ns);
    loop {
        match clock_nanosleep(
            ClockId::CLOCK_MONOTONIC,
            ClockNanosleepFlags::TIMER_ABSTIME,
            &ts,
        ) {
            Err(nix::errno::Errno::EINTR) => continue,
            // Any other error (EINVAL cannot happen with a normalised timespec) ends the wait:
            // the caller sees the time it woke at and accounts for it.
            _ => return,
        }
    }
}

/// Errors of the real-time utilities.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RtError {
    /// A loop period must be positive and below ~584 years.
    #[error("invalid loop period {0:?}: must be > 0")]
    InvalidPeriod(Duration),
}

// ---------------------------------------------------------------------------------------------
// Histogram
// ---------------------------------------------------------------------------------------------

/// Sub-buckets per power of two: 2^5 = 32 gives a relative resolution of 1/32 ≈ 3 %.
const SUB_BITS: u32 = 5;
const SUB: usize = 1 << SUB_BITS;
/// Values ≥ 2^MAX_EXP ns (≈ 37 min) land in the last bucket.
const MAX_EXP: u32 = 41;
/// Number of buckets: the exact range [0, 32) plus 32 per power of two from 2^5 to 2^MAX_EXP.
pub const HISTOGRAM_BUCKETS: usize = (MAX_EXP - SUB_BITS + 1) as usize * SUB;

/// A fixed-size log-linear histogram of durations in nanoseconds: values below 32 ns are exact,
/// above that each power of two is split into 32 buckets (≤ 3.2 % relative error). Recording is
/// O(1) and never allocates; percentiles return the upper edge of the bucket (conservative),
/// clamped to the exact maximum.
#[derive(Clone)]
pub struct Histogram {
    counts: [u32; HISTOGRAM_BUCKETS],
    total: u64,
    max: u64,
    min: u64,
    sum: u128,
}

impl fmt::Debug for Histogram {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Histogram")
            .field("count", &self.total)
            .field("min", &self.min())
            .field("p50", &self.percentile(50.0))
            .field("p99", &self.percentile(99.0))
            .field("max", &self.max())
            .finish()
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    /// An empty histogram.
    pub const fn new() -> Self {
        Self {
            counts: [0; HISTOGRAM_BUCKETS],
            total: 0,
            max: 0,
            min: u64::MAX,
            sum: 0,
        }
    }

    fn index(v: u64) -> usize {
        if v < SUB as u64 {
            return v as usize;
        }
        let msb = 63 - v.leading_zeros();
        if msb >= MAX_EXP {
            return HISTOGRAM_BUCKETS - 1;
        }
        let shift = msb - SUB_BITS;
        let top = (v >> shift) as usize; // in [SUB, 2·SUB)
        (shift as usize + 1) * SUB + (top - SUB)
    }

    /// The largest value that falls into bucket `i`.
    fn upper_edge(i: usize) -> u64 {
        if i < SUB {
            return i as u64;
        }
        let shift = (i / SUB - 1) as u32;
        let top = (i % SUB + SUB) as u64;
        ((top + 1) << shift) - 1
    }

    /// Records one value \[ns\].
    pub fn record(&mut self, v: u64) {
        let i = Self::index(v);
        self.counts[i] = self.counts[i].saturating_add(1);
        self.total += 1;
        self.max = self.max.max(v);
        self.min = self.min.min(v);
        self.sum += u128::from(v);
    }

    /// Number of values recorded.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// The largest value recorded (0 if empty).
    pub fn max(&self) -> u64 {
        self.max
    }

    /// The smallest value recorded (0 if empty).
    pub fn min(&self) -> u64 {
        if self.total == 0 { 0 } else { self.min }
    }

    /// The mean of the recorded values (0 if empty).
    pub fn mean(&self) -> u64 {
        if self.total == 0 {
            0
        } else {
            (self.sum / u128::from(self.total)) as u64
        }
    }

    /// The `p`-th percentile (0–100) \[ns\]: the upper edge of the bucket holding it, at most
    /// the exact maximum. 0 if empty; `p` outside [0, 100] (or NaN) is clamped.
    pub fn percentile(&self, p: f64) -> u64 {
        if self.total == 0 {
            return 0;
        }
        let p = if p.is_nan() {
            100.0
        } else {
            p.clamp(0.0, 100.0)
        };
        // The rank of the percentile, 1-based: the smallest value with at least p % at or below.
        let rank = ((p / 100.0) * self.total as f64).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += u64::from(c);
            if seen >= rank {
                return Self::upper_edge(i).min(self.max);
            }
        }
        self.max
    }

    /// Forgets every value.
    pub fn reset(&mut self) {
        *self = Self::new();
    }
}

// ---------------------------------------------------------------------------------------------
// Periodic loop
// ---------------------------------------------------------------------------------------------

/// Percentiles of one quantity \[ns\].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Percentiles {
    /// Median.
    pub p50: u64,
    /// 99th percentile.
    pub p99: u64,
    /// Maximum.
    pub max: u64,
}

impl Percentiles {
    fn of(h: &Histogram) -> Self {
        Self {
            p50: h.percentile(50.0),
            p99: h.percentile(99.0),
            max: h.max(),
        }
    }
}

/// Statistics of a [`PeriodicLoop`] since its start (or the last [`LoopStats::reset`]).
#[derive(Debug, Clone)]
pub struct LoopStats {
    /// Nominal period \[ns\].
    pub period_ns: u64,
    /// Completed waits, i.e. iterations of the body that were released.
    pub iterations: u64,
    /// Iterations whose body was still running at the next deadline.
    pub deadline_misses: u64,
    /// Deadlines skipped because of those overruns (≥ `deadline_misses`).
    pub skipped_periods: u64,
    /// The last measured period between two releases \[ns\] (0 before the second).
    pub last_period_ns: u64,
    /// |measured period − nominal| \[ns\], per release after the first.
    pub jitter: Histogram,
    /// Wake-up latency: release time − its deadline \[ns\].
    pub latency: Histogram,
}

impl LoopStats {
    fn new(period_ns: u64) -> Self {
        Self {
            period_ns,
            iterations: 0,
            deadline_misses: 0,
            skipped_periods: 0,
            last_period_ns: 0,
            jitter: Histogram::new(),
            latency: Histogram::new(),
        }
    }

    /// Jitter |period − T| percentiles \[ns\].
    pub fn jitter_percentiles(&self) -> Percentiles {
        Percentiles::of(&self.jitter)
    }

    /// Wake-up latency percentiles \[ns\].
    pub fn latency_percentiles(&self) -> Percentiles {
        Percentiles::of(&self.latency)
    }

    /// Clears the counters and histograms (the nominal period stays).
    pub fn reset(&mut self) {
        *self = Self::new(self.period_ns);
    }
}

impl fmt::Display for LoopStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let j = self.jitter_percentiles();
        let l = self.latency_percentiles();
        write!(
            f,
            "period {:.3} ms, {} iterations, {} deadline misses ({} periods skipped), \
             jitter p50 {:.1} µs p99 {:.1} µs max {:.1} µs, wake latency p50 {:.1} µs p99 {:.1} µs max {:.1} µs",
            self.period_ns as f64 / 1e6,
            self.iterations,
            self.deadline_misses,
            self.skipped_periods,
            j.p50 as f64 / 1e3,
            j.p99 as f64 / 1e3,
            j.max as f64 / 1e3,
            l.p50 as f64 / 1e3,
            l.p99 as f64 / 1e3,
            l.max as f64 / 1e3,
        )
    }
}

/// One release of a [`PeriodicLoop`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// Index of the deadline this release belongs to (0 = one period after start); skipped
    /// deadlines advance it by more than one.
    pub index: u64,
    /// The deadline \[ns, monotonic\].
    pub deadline_ns: u64,
    /// When the thread woke \[ns, monotonic\].
    pub wake_ns: u64,
    /// Deadlines skipped before this release because the previous body overran (0 normally).
    pub skipped: u64,
}

/// A periodic loop on absolute deadlines `start + (k + 1)·T` of `CLOCK_MONOTONIC`.
///
/// ```no_run
/// # use onboard::rt::{PeriodicLoop, period};
/// let mut lp = PeriodicLoop::new(period::SENSOR_FUSION).unwrap();
/// for _ in 0..100 {
///     let tick = lp.wait();   // sleeps until the next deadline
///     // … the body, which should end before tick.deadline_ns + T …
/// #   let _ = tick;
/// }
/// println!("{}", lp.stats());
/// ```
#[derive(Debug, Clone)]
pub struct PeriodicLoop {
    period_ns: u64,
    start_ns: u64,
    /// Index of the next deadline to release.
    next_index: u64,
    last_wake_ns: Option<u64>,
    stats: LoopStats,
}

impl PeriodicLoop {
    /// A loop whose first deadline is one period from now.
    pub fn new(period: Duration) -> Result<Self, RtError> {
        Self::starting_at(period, now_ns())
    }

    /// A loop whose deadlines are `start_ns + (k + 1)·T` (e.g. to align several loops).
    pub fn starting_at(period: Duration, start_ns: u64) -> Result<Self, RtError> {
        let period_ns = u64::try_from(period.as_nanos()).unwrap_or(0);
        if period_ns == 0 {
            return Err(RtError::InvalidPeriod(period));
        }
        Ok(Self {
            period_ns,
            start_ns,
            next_index: 0,
            last_wake_ns: None,
            stats: LoopStats::new(period_ns),
        })
    }

    /// The nominal period.
    pub fn period(&self) -> Duration {
        Duration::from_nanos(self.period_ns)
    }

    /// The next deadline \[ns, monotonic\].
    pub fn next_deadline_ns(&self) -> u64 {
        self.deadline(self.next_index)
    }

    fn deadline(&self, index: u64) -> u64 {
        self.start_ns
            .saturating_add(index.saturating_add(1).saturating_mul(self.period_ns))
    }

    /// Ends the current iteration and sleeps until the next deadline. If that deadline has
    /// already passed (the body overran), the iteration is counted as a deadline miss and the
    /// loop skips to the first deadline still in the future, so it never releases a burst of
    /// late iterations.
    pub fn wait(&mut self) -> Tick {
        self.wait_using(sleep_until_ns)
    }

    /// [`PeriodicLoop::wait`] with another way of passing the time until the deadline:
    /// `idle(deadline_ns)` must return at or after it (e.g. serve an event listener meanwhile,
    /// as the control task does with the state estimates).
    pub fn wait_using(&mut self, idle: impl FnOnce(u64)) -> Tick {
        let now = now_ns();
        let mut skipped = 0;
        // A deadline passed while the body ran: only the first release (no body yet) is exempt.
        if now >= self.next_deadline_ns() && self.last_wake_ns.is_some() {
            let late = now - self.next_deadline_ns();
            skipped = late / self.period_ns + 1;
            self.next_index += skipped;
            self.stats.deadline_misses += 1;
            self.stats.skipped_periods += skipped;
        }
        let deadline_ns = self.next_deadline_ns();
        idle(deadline_ns);
        sleep_until_ns(deadline_ns);
        let wake_ns = now_ns();
        self.stats
            .latency
            .record(wake_ns.saturating_sub(deadline_ns));
        if let Some(last) = self.last_wake_ns {
            let p = wake_ns.saturating_sub(last);
            self.stats.last_period_ns = p;
            self.stats.jitter.record(p.abs_diff(self.period_ns));
        }
        self.last_wake_ns = Some(wake_ns);
        self.stats.iterations += 1;
        let tick = Tick {
            index: self.next_index,
            deadline_ns,
            wake_ns,
            skipped,
        };
        self.next_index += 1;
        tick
    }

    /// The statistics so far.
    pub fn stats(&self) -> &LoopStats {
        &self.stats
    }

    /// Clears the statistics (e.g. after start-up, before the measured window).
    pub fn reset_stats(&mut self) {
        self.stats.reset();
    }
}

// ---------------------------------------------------------------------------------------------
// Real-time scheduling
// ---------------------------------------------------------------------------------------------

/// What to ask of the operating system for the calling thread (and, for `mlockall`, the process).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RealtimeRequest {
    /// SCHED_FIFO priority (1–99), usually one of [`priority`]; `None` keeps SCHED_OTHER.
    pub priority: Option<u8>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`: no page faults on the flight path. Process-wide.
    pub lock_memory: bool,
    /// Pin the calling thread to this CPU.
    pub cpu: Option<usize>,
    /// Timer slack of the calling thread \[ns\] (`PR_SET_TIMERSLACK`). Linux lets the timers of
    /// a SCHED_OTHER thread expire up to 50 µs late by default, so a loop refused SCHED_FIFO
    /// asks for 1 ns; SCHED_FIFO threads have no slack anyway.
    pub timer_slack_ns: Option<u64>,
}

impl RealtimeRequest {
    /// SCHED_FIFO at `priority` and `mlockall`, no pinning.
    pub fn new(priority: u8) -> Self {
        Self {
            priority: Some(priority),
            lock_memory: true,
            cpu: None,
            timer_slack_ns: Some(1),
        }
    }
}

/// The outcome of one part of a [`RealtimeRequest`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Grant {
    /// Not asked for.
    NotRequested,
    /// Granted by the operating system.
    Granted,
    /// Refused, with the reason (e.g. `EPERM: Operation not permitted`).
    Refused(String),
}

impl Grant {
    /// Was it granted?
    pub fn is_granted(&self) -> bool {
        matches!(self, Grant::Granted)
    }
}

impl fmt::Display for Grant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Grant::NotRequested => f.write_str("not requested"),
            Grant::Granted => f.write_str("granted"),
            Grant::Refused(why) => write!(f, "refused ({why})"),
        }
    }
}

/// Flag bits of [`RealtimeReport::flags`] (for the log metadata and the `LoopTiming` topic).
pub mod rt_flags {
    /// SCHED_FIFO was granted.
    pub const FIFO: u8 = 1 << 0;
    /// `mlockall` was granted.
    pub const MLOCK: u8 = 1 << 1;
    /// The thread was pinned to its CPU.
    pub const PINNED: u8 = 1 << 2;
    /// The timer slack was set.
    pub const TIMER_SLACK: u8 = 1 << 3;
}

/// Exactly what [`try_realtime`] was granted and refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RealtimeReport {
    /// What was asked.
    pub request: RealtimeRequest,
    /// SCHED_FIFO at `request.priority`.
    pub fifo: Grant,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub mlock: Grant,
    /// CPU pinning.
    pub pinning: Grant,
    /// Timer slack.
    pub timer_slack: Grant,
}

impl RealtimeReport {
    /// Was everything that was requested granted?
    pub fn fully_granted(&self) -> bool {
        [&self.fifo, &self.mlock, &self.pinning, &self.timer_slack]
            .iter()
            .all(|g| !matches!(g, Grant::Refused(_)))
    }

    /// The granted parts as [`rt_flags`] bits.
    pub fn flags(&self) -> u8 {
        let mut f = 0;
        if self.fifo.is_granted() {
            f |= rt_flags::FIFO;
        }
        if self.mlock.is_granted() {
            f |= rt_flags::MLOCK;
        }
        if self.pinning.is_granted() {
            f |= rt_flags::PINNED;
        }
        if self.timer_slack.is_granted() {
            f |= rt_flags::TIMER_SLACK;
        }
        f
    }
}

impl fmt::Display for RealtimeReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.request.priority {
            Some(p) => write!(f, "SCHED_FIFO {p}: {}", self.fifo)?,
            None => write!(f, "SCHED_FIFO: {}", self.fifo)?,
        }
        write!(f, "; mlockall: {}", self.mlock)?;
        match self.request.cpu {
            Some(c) => write!(f, "; pin to CPU {c}: {}", self.pinning)?,
            None => write!(f, "; CPU pinning: {}", self.pinning)?,
        }
        match self.request.timer_slack_ns {
            Some(ns) => write!(f, "; timer slack {ns} ns: {}", self.timer_slack),
            None => write!(f, "; timer slack: {}", self.timer_slack),
        }
    }
}

/// Asks for SCHED_FIFO at `priority` for the calling thread and `mlockall` for the process
/// ([`RealtimeRequest::new`]); see [`try_realtime_with`].
pub fn try_realtime(priority: u8) -> RealtimeReport {
    try_realtime_with(RealtimeRequest::new(priority))
}

/// Attempts each part of `request` and reports what was granted. Never fails: a refusal (no
/// `CAP_SYS_NICE` / `CAP_IPC_LOCK`, a container, CI) prints one warning on stderr and the
/// program goes on under SCHED_OTHER; keep [`RealtimeReport::flags`] for the log metadata.
pub fn try_realtime_with(request: RealtimeRequest) -> RealtimeReport {
    let fifo = match request.priority {
        None => Grant::NotRequested,
        Some(p) => set_fifo(p),
    };
    let mlock = if request.lock_memory {
        match mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            Ok(()) => Grant::Granted,
            Err(e) => Grant::Refused(errno_text(e)),
        }
    } else {
        Grant::NotRequested
    };
    let pinning = match request.cpu {
        None => Grant::NotRequested,
        Some(cpu) => pin_to_cpu(cpu),
    };
    let timer_slack = match request.timer_slack_ns {
        None => Grant::NotRequested,
        Some(ns) => match nix::sys::prctl::set_timerslack(ns.max(1) as _) {
            Ok(()) => Grant::Granted,
            Err(e) => Grant::Refused(errno_text(e)),
        },
    };
    let report = RealtimeReport {
        request,
        fifo,
        mlock,
        pinning,
        timer_slack,
    };
    if !report.fully_granted() {
        eprintln!("warning: real-time scheduling not fully granted, running best effort: {report}");
    }
    report
}

fn set_fifo(p: u8) -> Grant {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    if !(1..=99).contains(&p) {
        return Grant::Refused(format!("priority {p} outside 1..=99"));
    }
    let value = match ThreadPriorityValue::try_from(p) {
        Ok(v) => v,
        Err(e) => return Grant::Refused(e.to_string()),
    };
    match set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    ) {
        Ok(()) => Grant::Granted,
        Err(thread_priority::Error::OS(code)) => {
            Grant::Refused(errno_text(nix::errno::Errno::from_raw(code)))
        }
        Err(e) => Grant::Refused(e.to_string()),
    }
}

fn pin_to_cpu(cpu: usize) -> Grant {
    use nix::sched::{CpuSet, sched_setaffinity};
    use nix::unistd::Pid;
    let mut set = CpuSet::new();
    if let Err(e) = set.set(cpu) {
        return Grant::Refused(format!("CPU {cpu}: {}", errno_text(e)));
    }
    // Pid 0: the calling thread.
    match sched_setaffinity(Pid::from_raw(0), &set) {
        Ok(()) => Grant::Granted,
        Err(e) => Grant::Refused(format!("CPU {cpu}: {}", errno_text(e))),
    }
}

fn errno_text(e: nix::errno::Errno) -> String {
    format!("{e:?}: {}", e.desc())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_buckets_are_contiguous_and_bounded() {
        let mut prev_upper = None;
        for i in 0..HISTOGRAM_BUCKETS - 1 {
            let up = Histogram::upper_edge(i);
            if let Some(p) = prev_upper {
                assert_eq!(Histogram::index(p + 1), i, "bucket {i}");
            }
            assert_eq!(Histogram::index(up), i, "upper edge of {i}");
            prev_upper = Some(up);
        }
        // Relative resolution ≤ 1/32 above the exact range.
        for v in [33u64, 1000, 12_345, 1_000_000, 987_654_321] {
            let up = Histogram::upper_edge(Histogram::index(v));
            assert!(up >= v && (up - v) as f64 <= v as f64 / 32.0, "{v} → {up}");
        }
        assert_eq!(Histogram::index(u64::MAX), HISTOGRAM_BUCKETS - 1);
    }

    #[test]
    fn histogram_percentiles() {
        let mut h = Histogram::new();
        assert_eq!(h.percentile(50.0), 0);
        for v in 1..=100u64 {
            h.record(v * 1000);
        }
        assert_eq!(h.count(), 100);
        assert_eq!(h.max(), 100_000);
        assert_eq!(h.min(), 1000);
        let p50 = h.percentile(50.0);
        assert!((50_000..=51_600).contains(&p50), "{p50}");
        let p99 = h.percentile(99.0);
        assert!((99_000..=100_000).contains(&p99), "{p99}");
        assert_eq!(h.percentile(100.0), 100_000);
        assert_eq!(h.percentile(f64::NAN), 100_000);
        h.reset();
        assert_eq!(h.count(), 0);
    }

    #[test]
    fn zero_period_is_refused() {
        assert!(PeriodicLoop::new(Duration::ZERO).is_err());
    }

    #[test]
    fn priorities_follow_table_3_14() {
        let t = priority::TABLE_3_14;
        assert!(t.windows(2).all(|w| w[0].1 > w[1].1));
        assert_eq!(t[0], ("control", 60));
    }
}
