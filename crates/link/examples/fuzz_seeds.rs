//! Writes seed inputs for the fuzz targets of `fuzz/` (`cargo xtask fuzz` runs it): genuine
//! frames the decoders accept, so the fuzzer starts from inside the protocol instead of
//! guessing CRCs.
//!
//! `cargo run -p link --example fuzz_seeds -- <corpus dir>` writes `<dir>/vehicle_link/*` (frames
//! signed with the fuzz targets' key, timestamps inside their window) and `<dir>/ground_link/*`
//! (unsigned frames of what a ground station sends).

use link::dialect::MavMessage;
use link::{Link, LinkConfig, PeerState, SigningKey, SigningTime, WorldConvention, ground};
use std::path::PathBuf;
use std::time::Duration;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = PathBuf::from(
        std::env::args()
            .nth(1)
            .ok_or("usage: fuzz_seeds <corpus dir>")?,
    );
    // The fuzz targets' clock.
    let now = SigningTime::from_unix(Duration::from_secs(1_748_736_000));

    let vehicle = dir.join("vehicle_link");
    std::fs::create_dir_all(&vehicle)?;
    let key = SigningKey::from_passphrase("quadswarm fuzz swarm")?;
    let mut peer = Link::new(LinkConfig::new(key, 3, 1, 1));
    let mut prediction = [[0.0; 2]; 20];
    for (k, p) in prediction.iter_mut().enumerate() {
        *p = [0.25 * k as f64, -0.5 * k as f64];
    }
    let state = PeerState {
        sender: 3,
        t_us: 1_234_567,
        step: 42,
        state: [
            1.5, -2.0, 3.0, 0.5, -0.1, 0.0, 0.01, -0.03, 1.0, 0.5, 0.25, -0.75,
        ],
        prediction,
        len: 20,
    };
    let message = state.to_message()?;
    let mut datagram = Vec::new();
    for i in 0..3u64 {
        // 25 ms apart (signing time counts 10 µs).
        let frame = peer.encode_at(&message, now.plus(2_500 * i));
        std::fs::write(vehicle.join(format!("peer_state_{i}")), frame.as_bytes())?;
        datagram.extend_from_slice(frame.as_bytes());
    }
    std::fs::write(vehicle.join("three_frames"), &datagram)?;

    let ground_dir = dir.join("ground_link");
    std::fs::create_dir_all(&ground_dir)?;
    let key = SigningKey::from_passphrase("quadswarm fuzz ground")?;
    let mut station = Link::new(LinkConfig::new(key, 255, 190, 2));
    let messages: Vec<(&str, MavMessage)> = vec![
        (
            "target",
            ground::set_position_target(1, [1.0, -2.0, 1.5], Some(0.5), WorldConvention::Nwu),
        ),
        ("param_value", ground::param_value("MASS", 0.4234, 0, 51)),
        (
            "servo",
            ground::servo_output(1000, [50.0, 51.0, 52.0, 53.0]),
        ),
        ("peer_state", message),
    ];
    for (name, m) in &messages {
        std::fs::write(ground_dir.join(name), station.encode_unsigned(m).as_bytes())?;
    }
    println!("seeds in {}", dir.display());
    Ok(())
}
