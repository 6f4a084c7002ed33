//! A datagram on a vehicle's link to its peers (signed frames only, as flown): the decoder
//! never panics, and whatever it accepts converts to the project's types with finite values.
#![no_main]

use libfuzzer_sys::fuzz_target;
use link::{Inbound, Link, LinkConfig, SigningKey, SigningTime};
use std::time::Duration;

fuzz_target!(|datagram: &[u8]| {
    let key = SigningKey::from_passphrase("quadswarm fuzz swarm").expect("key");
    let mut link = Link::new(LinkConfig::new(key, 1, 1, 1));
    let now = SigningTime::from_unix(Duration::from_secs(1_748_736_000));
    link.receive_datagram_at(datagram, now, |r| {
        if let Ok(received) = r
            && let Inbound::Peer(peer) = &received.inbound
        {
            assert!(peer.state.iter().all(|v| v.is_finite()));
        }
    });
});
