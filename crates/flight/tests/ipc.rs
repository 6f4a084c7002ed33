//! iceoryx2 wrappers: data between threads with the event wake-up, and dead-node cleanup after a
//! process is killed. Each test uses its own namespace (pid + test name) so parallel tests and
//! earlier runs never share a service.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use flight::ipc::{self, IpcError, TaskNode};
use flight::rt::{Histogram, now_ns};
use flight::topics::{ImuSample, PwmCommand, Stamp, imu_saturation};

fn namespace(test: &str) -> String {
    format!("quadswarm-test-{}-{test}", std::process::id())
}

fn sample(i: u64) -> ImuSample {
    let x = i as f64;
    ImuSample {
        stamp: Stamp::new(now_ns(), i),
        gyro: [x * 1e-3, -x * 2e-3, 0.5],
        accel: [0.1, -0.2, 9.81 + x * 1e-6],
        saturation: if i.is_multiple_of(7) {
            imu_saturation::ACCEL_Z
        } else {
            0
        },
        mag: [22.0, -x * 1e-3, -41.0],
        mag_fresh: u8::from(i.is_multiple_of(2)),
        reserved: [0; 6],
    }
}

/// One thread publishes IMU samples, another sleeps on the event service and receives them:
/// every sample arrives intact and in order. Lock-step (the publisher waits for the receiver's
/// acknowledgement) so that no sample is overwritten however loaded the machine is; the
/// wake-up latency is printed, not asserted.
#[test]
fn imu_samples_cross_threads_intact_and_in_order_with_event_wakeup() {
    const N: u64 = 500;
    let ns = namespace("imu");
    let (ready_tx, ready_rx) = mpsc::channel();
    let (ack_tx, ack_rx) = mpsc::channel::<u64>();

    let ns_rx = ns.clone();
    let receiver = std::thread::spawn(move || -> Result<(Vec<ImuSample>, Histogram), IpcError> {
        // Ports are not Send: the node and its ports live on this thread.
        let node = TaskNode::new("test/control", &ns_rx, 0)?;
        let mut sub = node.subscriber::<ImuSample>()?;
        ready_tx.send(()).ok();
        let mut got = Vec::with_capacity(N as usize);
        let mut latency = Histogram::new();
        let mut idle = 0;
        while (got.len() as u64) < N && idle < 50 {
            let wake = sub.wait(Duration::from_millis(100))?;
            if wake.timed_out() {
                idle += 1;
                continue;
            }
            sub.drain(|m| {
                latency.record(now_ns().saturating_sub(m.stamp.t_ns));
                ack_tx.send(m.stamp.seq).ok();
                got.push(m);
            })?;
        }
        assert_eq!(sub.stats().rejected, 0);
        assert_eq!(sub.stats().gaps, 0);
        Ok((got, latency))
    });

    ready_rx
        .recv_timeout(Duration::from_secs(10))
        .expect("receiver ready");
    let node = TaskNode::new("test/sensor", &ns, 0).expect("node");
    let mut publisher = node.publisher::<ImuSample>().expect("publisher");
    let mut sent = Vec::new();
    for i in 0..N {
        let m = sample(i);
        let delivered = publisher.send(&m).expect("send");
        assert_eq!(delivered, 1, "one subscriber connected");
        sent.push(m);
        let ack = ack_rx
            .recv_timeout(Duration::from_secs(5))
            .expect("receiver acknowledges");
        assert_eq!(ack, i);
    }
    let (got, latency) = receiver.join().expect("receiver thread").expect("ipc");
    assert_eq!(got.len(), sent.len());
    for (a, b) in got.iter().zip(&sent) {
        assert_eq!(a, b, "intact");
    }
    assert!(
        got.windows(2).all(|w| w[1].stamp.seq == w[0].stamp.seq + 1),
        "in order"
    );
    println!(
        "publish → woken subscriber latency over {N} samples: p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        latency.percentile(50.0) as f64 / 1e3,
        latency.percentile(99.0) as f64 / 1e3,
        latency.max() as f64 / 1e3
    );
}

/// A subscriber created after the publisher gets the newest IMU sample from the history (1),
/// `latest` returns the newest of several, and invalid messages are refused before sending.
#[test]
fn history_latest_and_validation() {
    let ns = namespace("latest");
    let node = TaskNode::new("test/latest", &ns, 3).expect("node");
    let mut publisher = node.publisher::<ImuSample>().expect("publisher");
    publisher.send(&sample(0)).expect("send");
    let mut sub = node.subscriber::<ImuSample>().expect("subscriber");
    // History is delivered by the publisher when it next sends or updates its connections.
    assert_eq!(sub.latest().expect("latest"), None);
    publisher.update_connections().expect("update");
    assert_eq!(sub.latest().expect("latest").map(|m| m.stamp.seq), Some(0));
    for i in 1..=3 {
        publisher.send(&sample(i)).expect("send");
    }
    // Each send notified: the wait returns at once.
    let wake = sub.wait(Duration::from_millis(500)).expect("wait");
    assert!(wake.data >= 1, "{wake:?}");
    assert_eq!(sub.latest().expect("latest").map(|m| m.stamp.seq), Some(3));
    assert_eq!(sub.latest().expect("latest"), None);
    // Nothing more: the wait times out.
    assert!(
        sub.wait(Duration::from_millis(20))
            .expect("wait")
            .timed_out()
    );

    let mut bad = sample(4);
    bad.gyro[1] = f64::NAN;
    assert!(matches!(publisher.send(&bad), Err(IpcError::Invalid(_))));

    // PWM: history 0, so a late subscriber starts empty.
    let mut pwm_pub = node.publisher::<PwmCommand>().expect("publisher");
    let cmd = PwmCommand {
        stamp: Stamp::new(now_ns(), 0),
        pwm: [56.7; 4],
        ..PwmCommand::default()
    };
    pwm_pub.send(&cmd).expect("send");
    let mut pwm_sub = node.subscriber::<PwmCommand>().expect("subscriber");
    assert_eq!(pwm_sub.latest().expect("latest"), None);
    pwm_pub.send(&cmd).expect("send");
    assert_eq!(pwm_sub.latest().expect("latest"), Some(cmd));
}

const CHILD_ENV: &str = "QUADSWARM_IPC_TEST_CHILD_NS";
/// Printed by the child once it published (libtest may print on the same line before it).
const READY: &str = "quadswarm-child-ready";

/// Not a test on its own: when the parent re-runs this binary with `CHILD_ENV` set, this is the
/// child process that publishes and then waits to be killed.
#[test]
fn child_publisher_process() {
    let Ok(ns) = std::env::var(CHILD_ENV) else {
        return;
    };
    let node = TaskNode::new("test/doomed", &ns, 0).expect("child node");
    let mut publisher = node.publisher::<ImuSample>().expect("child publisher");
    publisher.send(&sample(0)).expect("child send");
    println!("{READY}");
    std::thread::sleep(Duration::from_secs(30));
}

/// A publisher process killed with SIGKILL leaves a dead node; `cleanup_dead_nodes` finds it,
/// removes its resources and the subscriber's listener is told the publisher is dead.
#[test]
fn killed_publisher_is_detected_and_cleaned_up() {
    let ns = namespace("dead");
    let node = TaskNode::new("test/survivor", &ns, 0).expect("node");
    let mut sub = node.subscriber::<ImuSample>().expect("subscriber");

    let mut child = Command::new(std::env::current_exe().expect("test binary"))
        .args([
            "--exact",
            "child_publisher_process",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, &ns)
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn child");
    let stdout = child.stdout.take().expect("child stdout");
    let mut ready = false;
    for line in BufReader::new(stdout).lines() {
        if line.expect("child output").contains(READY) {
            ready = true;
            break;
        }
    }
    assert!(ready, "child published");
    let child_pid = child.id() as i32;
    assert!(
        ipc::list_nodes(&ipc::config())
            .expect("list")
            .iter()
            .any(|n| {
                n.name == "test/doomed" && n.pid == child_pid && n.liveness == ipc::Liveness::Alive
            })
    );
    assert_eq!(sub.latest().expect("latest").map(|m| m.stamp.seq), Some(0));
    child.kill().expect("SIGKILL");
    child.wait().expect("reap");

    let t0 = now_ns();
    let report = node.cleanup_dead_nodes().expect("cleanup");
    let cleanup_ms = (now_ns() - t0) as f64 / 1e6;
    assert!(
        report.cleaned.iter().any(|n| n == "test/doomed"),
        "{report:?}"
    );
    let wake = sub.wait(Duration::from_secs(1)).expect("wait");
    assert!(wake.publisher_dead, "{wake:?}");
    println!("dead node cleaned in {cleanup_ms:.2} ms: {report:?}");
    assert!(!ipc::is_alive(&ipc::config(), "test/doomed").expect("list"));
}
