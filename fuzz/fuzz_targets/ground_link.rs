//! A datagram on the ground link as a lab bench runs it (unsigned frames accepted, so arbitrary
//! payloads reach the parsers): every frame the decoder accepts goes through the ground link's
//! request parser, which never panics and returns only finite targets.
#![no_main]

use libfuzzer_sys::fuzz_target;
use link::ground::{GroundRequest, request};
use link::{Inbound, Link, LinkConfig, SigningKey, SigningTime, WorldConvention};
use std::time::Duration;

fuzz_target!(|datagram: &[u8]| {
    let key = SigningKey::from_passphrase("quadswarm fuzz ground").expect("key");
    let mut config = LinkConfig::new(key, 1, 1, 2);
    config.allow_unsigned = true;
    let mut link = Link::new(config);
    let now = SigningTime::from_unix(Duration::from_secs(1_748_736_000));
    link.receive_datagram_at(datagram, now, |r| {
        let Ok(received) = r else { return };
        let Inbound::Other(message) = &received.inbound else {
            return;
        };
        let sender = (received.header.system_id, received.header.component_id);
        for own in [1, received.header.system_id] {
            if let Ok(Some(GroundRequest::Target(target))) =
                request(message, own, sender, WorldConvention::Nwu)
            {
                assert!(target.position.iter().all(|v| v.is_finite()));
            }
        }
    });
});
