//! Sensor → control latency through iceoryx2: a "sensor" thread publishes `StateEstimate`s on
//! absolute deadlines, a "control" thread sleeps on the event service, wakes, takes the newest
//! estimate and records now − stamp. Prints p50/p99/max over the run.
//!
//! ```sh
//! cargo run --release -p flight --example ipc_latency                 # 10 000 messages, 1 kHz
//! cargo run --release -p flight --example ipc_latency -- 20000 500    # count, period [µs]
//! cargo run --release -p flight --example ipc_latency -- 10000 1000 mlock   # and mlockall
//! cargo run --release -p flight --example ipc_latency -- 2000 10000 serve   # the control task's wait
//! ```
//!
//! Both threads ask for SCHED_FIFO at their Table 3.14 priority (sensor fusion 50, control 60);
//! the report says whether that was granted. `mlockall` (process-wide) only on request.

use std::sync::mpsc;
use std::time::Duration;

use flight::ipc::{IpcError, TaskNode};
use flight::rt::{self, Histogram, PeriodicLoop, RealtimeRequest, priority};
use flight::topics::{Stamp, StateEstimate};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let count: u64 = args
        .next()
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or(10_000);
    let period_us: u64 = args.next().map(|a| a.parse()).transpose()?.unwrap_or(1000);
    // Flags after them: `mlock` adds mlockall(MCL_CURRENT | MCL_FUTURE) to the sensor's request;
    // `serve` makes the control thread serve the topic until 25 ms deadlines
    // (`TopicSubscriber::serve_until`, the control task's wait) instead of waiting per message.
    let flags: Vec<String> = args.collect();
    let lock_memory = flags.iter().any(|f| f == "mlock");
    let serve = flags.iter().any(|f| f == "serve");
    let ns = format!("quadswarm-bench-{}", std::process::id());
    println!(
        "ipc_latency: {count} StateEstimate ({} B) at {period_us} µs, iceoryx2 ipc::Service, event wake-up",
        std::mem::size_of::<StateEstimate>()
    );

    let (ready_tx, ready_rx) = mpsc::channel();
    let ns_ctl = ns.clone();
    let control = std::thread::spawn(move || -> Result<_, IpcError> {
        let report = rt::try_realtime_with(RealtimeRequest {
            priority: Some(priority::CONTROL),
            lock_memory: false,
            cpu: None,
            timer_slack_ns: Some(1),
        });
        let node = TaskNode::new("bench/control", &ns_ctl, 0)?;
        let mut sub = node.subscriber::<StateEstimate>()?;
        ready_tx.send(()).ok();
        let mut latency = Histogram::new();
        let mut last_seq = None;
        if serve {
            let mut deadline = rt::now_ns();
            let mut idle = 0;
            while last_seq.is_none_or(|s| s + 1 < count) && idle < 20 {
                deadline += 25_000_000;
                let before = sub.stats().received;
                sub.serve_until(deadline, |m, received_ns| {
                    latency.record(received_ns.saturating_sub(m.stamp.t_ns));
                    last_seq = Some(m.stamp.seq);
                })?;
                idle = if sub.stats().received == before {
                    idle + 1
                } else {
                    0
                };
            }
            return Ok((report, latency, sub.stats(), last_seq));
        }
        while last_seq.is_none_or(|s| s + 1 < count) {
            let wake = sub.wait(Duration::from_millis(500))?;
            if wake.timed_out() {
                break;
            }
            // The controller's view: only the newest estimate matters.
            if let Some(m) = sub.latest()? {
                latency.record(rt::now_ns().saturating_sub(m.stamp.t_ns));
                last_seq = Some(m.stamp.seq);
            }
        }
        Ok((report, latency, sub.stats(), last_seq))
    });

    ready_rx.recv_timeout(Duration::from_secs(10))?;
    let sensor_report = rt::try_realtime_with(RealtimeRequest {
        priority: Some(priority::SENSOR_FUSION),
        lock_memory,
        cpu: None,
        timer_slack_ns: Some(1),
    });
    let node = TaskNode::new("bench/sensor", &ns, 0)?;
    let mut publisher = node.publisher::<StateEstimate>()?;
    let mut lp = PeriodicLoop::new(Duration::from_micros(period_us))?;
    let mut send_cost = Histogram::new();
    let mut msg = StateEstimate::default();
    for seq in 0..count {
        lp.wait();
        msg.state[0] = seq as f64 * 1e-3;
        let t = rt::now_ns();
        msg.stamp = Stamp::new(t, seq);
        publisher.send(&msg)?;
        send_cost.record(rt::now_ns() - t);
    }
    let (control_report, latency, stats, last_seq) = control.join().expect("control thread")?;

    let us = |ns: u64| ns as f64 / 1e3;
    println!("real time, sensor thread:  {sensor_report}");
    println!("real time, control thread: {control_report}");
    println!(
        "control received {} of {count} messages (last seq {last_seq:?}, {} lost), acted on {} \
         (the others were superseded by a newer one at the same wake-up)",
        stats.received,
        stats.gaps,
        latency.count(),
    );
    println!(
        "sensor → control latency: p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs, mean {:.1} µs",
        us(latency.percentile(50.0)),
        us(latency.percentile(99.0)),
        us(latency.max()),
        us(latency.mean())
    );
    println!(
        "send (validate + loan + write + send + notify): p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        us(send_cost.percentile(50.0)),
        us(send_cost.percentile(99.0)),
        us(send_cost.max())
    );
    println!("sensor loop: {}", lp.stats());
    Ok(())
}
