//! Periodic loops on absolute deadlines and the real-time request. Counts are asserted, times
//! only printed (this machine is loaded and not real-time).

use std::time::Duration;

use flight::rt::{self, Grant, PeriodicLoop, RealtimeRequest, priority, rt_flags};

/// 50 periods at 100 Hz (0.5 s): the loop reports 50 iterations and its deadlines advance by one
/// period each, except where it skipped after a (load-induced) miss.
#[test]
fn fifty_periods_at_100_hz() {
    let mut lp = PeriodicLoop::new(Duration::from_millis(10)).expect("loop");
    let t0 = rt::now_ns();
    let mut ticks = Vec::new();
    for _ in 0..50 {
        let tick = lp.wait();
        assert!(
            tick.wake_ns >= tick.deadline_ns,
            "never wakes before its deadline"
        );
        ticks.push(tick);
    }
    let elapsed = rt::now_ns() - t0;
    let s = lp.stats();
    assert_eq!(s.iterations, 50);
    assert_eq!(s.jitter.count(), 49);
    assert_eq!(s.latency.count(), 50);
    for w in ticks.windows(2) {
        assert_eq!(w[1].index, w[0].index + 1 + w[1].skipped);
        assert_eq!(
            w[1].deadline_ns - w[0].deadline_ns,
            (1 + w[1].skipped) * 10_000_000
        );
    }
    assert_eq!(ticks[49].index, 49 + s.skipped_periods);
    assert!(
        elapsed >= 49 * 10_000_000,
        "absolute deadlines: at least 49 periods passed"
    );
    println!("{:.3} s for 50 periods: {s}", elapsed as f64 / 1e9);
}

/// A body that runs 2.5 periods is one deadline miss; the loop skips the deadlines that passed
/// (no burst of late iterations) and goes on at the period.
#[test]
fn an_overrunning_body_is_counted_and_skipped() {
    let mut lp = PeriodicLoop::new(Duration::from_millis(10)).expect("loop");
    let mut overrun_tick = None;
    for i in 0..20 {
        let tick = lp.wait();
        if i == 11 {
            overrun_tick = Some(tick);
        }
        if i == 10 {
            std::thread::sleep(Duration::from_millis(25));
        }
    }
    let s = lp.stats();
    assert_eq!(s.iterations, 20);
    assert!(s.deadline_misses >= 1, "{s}");
    let after = overrun_tick.expect("tick after the overrun");
    assert!(
        after.skipped >= 2,
        "25 ms over a 10 ms period passes ≥ 2 deadlines: {after:?}"
    );
    assert!(s.skipped_periods >= after.skipped);
    println!("{s}");
}

/// The request never fails the program; on a machine without the privileges the report says
/// which part was refused and the flags carry only what was granted.
#[test]
fn try_realtime_reports_without_failing() {
    // On a thread of its own, so SCHED_FIFO (if granted) ends with it; no mlockall in a test.
    let report = std::thread::spawn(|| {
        rt::try_realtime_with(RealtimeRequest {
            priority: Some(priority::OPERATOR),
            lock_memory: false,
            cpu: Some(0),
            timer_slack_ns: Some(1),
        })
    })
    .join()
    .expect("thread");
    println!("real-time report: {report}");
    assert_eq!(report.mlock, Grant::NotRequested);
    assert_ne!(report.fifo, Grant::NotRequested);
    assert_eq!(
        report.fifo.is_granted(),
        report.flags() & rt_flags::FIFO != 0
    );
    assert_eq!(
        report.pinning.is_granted(),
        report.flags() & rt_flags::PINNED != 0
    );
    assert_eq!(report.flags() & rt_flags::MLOCK, 0);
    assert_eq!(
        report.timer_slack.is_granted(),
        report.flags() & rt_flags::TIMER_SLACK != 0
    );

    let bad = rt::try_realtime_with(RealtimeRequest {
        priority: Some(0),
        lock_memory: false,
        cpu: None,
        timer_slack_ns: None,
    });
    assert!(matches!(bad.fifo, Grant::Refused(_)));
    assert!(!bad.fully_granted());
}
