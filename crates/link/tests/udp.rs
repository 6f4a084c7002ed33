//! The UDP transport on loopback, and the links' guarantee: an unsigned, replayed, tampered
//! or foreign-key packet never reaches the control task.

mod common;

use common::{key, link, other_key, payload, raw_frame};
use link::dialect::{HEARTBEAT_DATA, MavMessage, QUAD_PEER_STATE_ID};
use link::{Inbound, Link, LinkConfig, PeerState, SigningTime, UdpLink};
use std::net::UdpSocket;
use std::sync::mpsc;
use std::time::{Duration, Instant};

fn peer(step: u32) -> PeerState {
    PeerState {
        sender: 3,
        t_us: u64::from(step) * 25_000,
        step,
        state: [0.5; 12],
        prediction: [[1.0, -1.0]; 20],
        len: 20,
    }
}

/// Poll `rx` until `n` datagrams were read or 2 s passed.
fn drain(rx: &mut UdpLink, n: usize, mut on: impl FnMut(link::Received)) -> usize {
    let deadline = Instant::now() + Duration::from_secs(2);
    let mut read = 0;
    while read < n && Instant::now() < deadline {
        read += rx.poll(64, |r, _| on(r)).unwrap();
        if read < n {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    read
}

#[test]
fn loopback_send_and_poll() {
    let mut a = UdpLink::bind("127.0.0.1:0", link(3, 0)).unwrap();
    let mut b = UdpLink::bind("127.0.0.1:0", link(1, 0)).unwrap();
    a.set_destinations(vec![b.local_addr().unwrap()]);
    assert_eq!(a.destinations().len(), 1);
    // Nothing pending: poll returns at once.
    assert_eq!(b.poll(8, |_, _| panic!("nothing was sent")).unwrap(), 0);
    for step in 0..10 {
        assert_eq!(a.send(&peer(step).to_message().unwrap()).unwrap(), 1);
    }
    let mut got = Vec::new();
    assert_eq!(drain(&mut b, 10, |r| got.push(r)), 10);
    let steps: Vec<u32> = got
        .iter()
        .map(|r| match r.inbound {
            Inbound::Peer(p) => p.step,
            _ => panic!("not a peer state"),
        })
        .collect();
    assert_eq!(steps, (0..10).collect::<Vec<_>>());
    assert_eq!(b.link().counters().accepted, 10);
    // And back the other way with send_to.
    a.send_to(
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT),
        b.local_addr().unwrap(),
    )
    .unwrap();
    b.send_to(
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT),
        a.local_addr().unwrap(),
    )
    .unwrap();
    assert_eq!(drain(&mut a, 1, |_| {}), 1);
    assert_eq!(a.link().counters().accepted, 1);
}

/// A comm task receives on UDP and forwards to a "control task" over a channel: of a stream
/// mixing genuine frames with unsigned, replayed, tampered, foreign-key and garbage packets, only
/// the genuine frames arrive, each once, and every other packet is counted by its reason.
#[test]
fn only_authentic_fresh_packets_reach_the_control_task() {
    let mut comm = UdpLink::bind("127.0.0.1:0", link(1, 0)).unwrap();
    let target = comm.local_addr().unwrap();
    let (to_control, control) = mpsc::channel::<PeerState>();
    let control_task = std::thread::spawn(move || control.iter().collect::<Vec<_>>());

    let mut vehicle = Link::new(LinkConfig::new(key(), 3, 1, 0));
    let mut intruder = Link::new(LinkConfig::new(other_key(), 3, 1, 0));
    let wire = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut sent_genuine = Vec::new();
    let mut datagrams = 0;
    let mut send = |bytes: &[u8]| {
        wire.send_to(bytes, target).unwrap();
        datagrams += 1;
    };
    for step in 0..20 {
        let now = SigningTime::now();
        let genuine = vehicle.encode_at(&peer(step).to_message().unwrap(), now);
        send(genuine.as_bytes());
        sent_genuine.push(step);
        // The same frame again (a replay), unsigned, tampered, foreign key, garbage.
        send(genuine.as_bytes());
        let p = payload(&peer(1000 + step).to_message().unwrap());
        send(&raw_frame(3, 1, 0, QUAD_PEER_STATE_ID, &p, None));
        let mut tampered = genuine.as_bytes().to_vec();
        tampered[20] ^= 0x10;
        send(&tampered);
        send(
            intruder
                .encode_at(&peer(2000 + step).to_message().unwrap(), now)
                .as_bytes(),
        );
        send(&[0xFD, 0x00, 0x01, 0x02, 0x03]);
    }
    let mut read = 0;
    let deadline = Instant::now() + Duration::from_secs(3);
    while read < datagrams && Instant::now() < deadline {
        read += comm
            .poll(256, |r, _| {
                if let Inbound::Peer(p) = r.inbound {
                    to_control.send(p).unwrap();
                }
            })
            .unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(read, datagrams, "loopback lost datagrams");
    drop(to_control);
    let delivered = control_task.join().unwrap();
    let steps: Vec<u32> = delivered.iter().map(|p| p.step).collect();
    assert_eq!(steps, sent_genuine);
    assert!(delivered.iter().all(|p| p.sender == 3));
    let c = comm.link().counters();
    assert_eq!(c.accepted, 20);
    assert_eq!(c.replayed, 20);
    assert_eq!(c.unsigned, 20);
    assert_eq!(c.bad_crc, 20);
    assert_eq!(c.bad_signature, 20);
    assert_eq!(c.truncated, 20);
    assert_eq!(c.dropped(), 100);
}
