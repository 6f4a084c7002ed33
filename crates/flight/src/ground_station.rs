//! `flight ground`: the thesis' operator keyboard (3.7, `threadKeyReading()`) as a ground
//! station of the signed MAVLink link, so the vehicle itself never reads a keyboard.
//!
//! | key | does |
//! |---|---|
//! | `a` / `d` | arm / disarm |
//! | `t` / `l` | take off / land |
//! | `k` | kill: motors off at once |
//! | arrows | step the target north / south / west / east (world +x, −x, +y, −y) |
//! | `+` / `-` | step the target up / down |
//! | `1` … `9`, `0` | talk to vehicle (system id) 1 … 9, or to all |
//! | `q` | quit |
//!
//! The station listens like QGroundControl (default UDP 14550): the vehicles stream telemetry to
//! it, and it sends to every vehicle it heard (or was given with `--vehicle`). A target step
//! moves each addressed vehicle's current target (its `POSITION_TARGET_LOCAL_NED`).

use std::collections::BTreeMap;
use std::io::{self, Read, Write};
use std::net::SocketAddr;
use std::sync::mpsc;
use std::time::Duration;

use link::dialect::{COMMAND_LONG_DATA, MavCmd, MavMessage};
use link::{Inbound, Link, LinkConfig, SigningKey, UdpLink, WorldConvention};

/// Link id of a ground station's signatures.
pub const STATION_LINK_ID: u8 = 3;

/// A key of the operator keyboard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Key {
    /// `a`.
    Arm,
    /// `d`.
    Disarm,
    /// `t`.
    TakeOff,
    /// `l`.
    Land,
    /// `k`.
    Kill,
    /// Arrows, `+`, `-`: a step of the target in world axes (units of the step size).
    Step([f64; 3]),
    /// `0` … `9`: the vehicle talked to (0 = all).
    Select(u8),
    /// `q`.
    Quit,
}

/// The keys in `bytes` (a terminal in raw mode sends arrows as `ESC [ A` … `ESC [ D`); other
/// bytes are skipped.
pub fn decode_keys(bytes: &[u8]) -> Vec<Key> {
    let mut keys = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let b = bytes[i];
        i += 1;
        let key = match b {
            b'a' => Key::Arm,
            b'd' => Key::Disarm,
            b't' => Key::TakeOff,
            b'l' => Key::Land,
            b'k' => Key::Kill,
            b'q' | 3 => Key::Quit, // 3: Ctrl-C in raw mode
            b'+' | b'=' => Key::Step([0.0, 0.0, 1.0]),
            b'-' | b'_' => Key::Step([0.0, 0.0, -1.0]),
            b'0'..=b'9' => Key::Select(b - b'0'),
            // A control sequence `ESC [ parameters final`: only the bare arrows mean something
            // here; the rest (F-keys, Ctrl-arrows, PgUp) are skipped whole, so their digits
            // never select a vehicle.
            0x1b if bytes.get(i) == Some(&b'[') => {
                let start = i + 1;
                let end = bytes[start..]
                    .iter()
                    .position(|b| (0x40..=0x7e).contains(b))
                    .map_or(bytes.len(), |k| start + k);
                i = (end + 1).min(bytes.len());
                match (end - start, bytes.get(end)) {
                    (0, Some(b'A')) => Key::Step([1.0, 0.0, 0.0]),
                    (0, Some(b'B')) => Key::Step([-1.0, 0.0, 0.0]),
                    (0, Some(b'D')) => Key::Step([0.0, 1.0, 0.0]),
                    (0, Some(b'C')) => Key::Step([0.0, -1.0, 0.0]),
                    _ => continue,
                }
            }
            _ => continue,
        };
        keys.push(key);
    }
    keys
}

/// How to run the keyboard station.
#[derive(Debug, Clone)]
pub struct StationOptions {
    /// Where it listens for the vehicles' telemetry.
    pub listen: SocketAddr,
    /// Vehicles' ground ports to send to before (or without) hearing them.
    pub vehicles: Vec<SocketAddr>,
    /// The ground key.
    pub key: SigningKey,
    /// One target step \[m\].
    pub step: f64,
    /// This station's system id (255: a ground station).
    pub system_id: u8,
}

/// What the station knows of a vehicle.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct VehicleView {
    /// Failsafe mode code (HEARTBEAT custom mode).
    pub mode: Option<u32>,
    /// Position \[m, world\].
    pub position: Option<[f64; 3]>,
    /// The target it reports \[m, world\].
    pub target: Option<[f64; 3]>,
    /// The last target this station gave it in this flight \[m, world\]: steps add to it.
    pub commanded: Option<[f64; 3]>,
}

/// The keyboard station: its link and its view of the vehicles.
pub struct Station {
    udp: UdpLink,
    fixed: Vec<SocketAddr>,
    step: f64,
    selected: u8,
    vehicles: BTreeMap<u8, (SocketAddr, VehicleView)>,
    convention: WorldConvention,
}

fn mode_name(code: u32) -> String {
    u8::try_from(code)
        .ok()
        .and_then(|c| crate::failsafe::Mode::try_from(c).ok())
        .map_or_else(|| format!("mode {code}"), |m| format!("{m:?}"))
}

impl Station {
    /// Binds the station.
    pub fn bind(options: &StationOptions) -> io::Result<Self> {
        let config = LinkConfig::new(options.key.clone(), options.system_id, 190, STATION_LINK_ID);
        let convention = config.convention;
        let mut udp = UdpLink::bind(options.listen, Link::new(config))?;
        udp.set_destinations(options.vehicles.clone());
        Ok(Self {
            udp,
            fixed: options.vehicles.clone(),
            step: options.step,
            selected: 0,
            vehicles: BTreeMap::new(),
            convention,
        })
    }

    /// The vehicles heard so far.
    pub fn vehicles(&self) -> &BTreeMap<u8, (SocketAddr, VehicleView)> {
        &self.vehicles
    }

    /// The vehicle talked to (0: all).
    pub fn selected(&self) -> u8 {
        self.selected
    }

    /// Reads the vehicles' telemetry; writes what an operator must see (mode changes, acks,
    /// status texts) to `out`.
    pub fn poll(&mut self, out: &mut impl Write) -> io::Result<()> {
        let mut lines = Vec::new();
        let mut learned = false;
        let convention = self.convention;
        let vehicles = &mut self.vehicles;
        self.udp.poll(64, |r, from| {
            let Inbound::Other(msg) = r.inbound else {
                return;
            };
            let id = r.header.system_id;
            let entry = vehicles.entry(id).or_insert_with(|| {
                learned = true;
                (from, VehicleView::default())
            });
            if entry.0 != from {
                // A restarted vehicle on another port.
                entry.0 = from;
                learned = true;
            }
            let view = &mut entry.1;
            match msg {
                MavMessage::HEARTBEAT(h) => {
                    if view.mode != Some(h.custom_mode) {
                        lines.push(format!("vehicle {id}: {}", mode_name(h.custom_mode)));
                        // The vehicle forgets operator targets on arming and landing.
                        view.commanded = None;
                    }
                    view.mode = Some(h.custom_mode);
                }
                MavMessage::LOCAL_POSITION_NED(p) => {
                    let ned = [p.x, p.y, p.z].map(f64::from);
                    view.position = Some(convention.position_from_ned(ned));
                }
                MavMessage::POSITION_TARGET_LOCAL_NED(p) => {
                    let ned = [p.x, p.y, p.z].map(f64::from);
                    view.target = Some(convention.position_from_ned(ned));
                }
                MavMessage::COMMAND_ACK(a) => {
                    lines.push(format!("vehicle {id}: {:?} {:?}", a.command, a.result));
                }
                MavMessage::STATUSTEXT(s) => {
                    let text = s.text.to_str().unwrap_or("(not UTF-8)").to_owned();
                    lines.push(format!("vehicle {id}: {text}"));
                }
                _ => {}
            }
        })?;
        if learned {
            let mut destinations = self.fixed.clone();
            destinations.extend(
                self.vehicles
                    .values()
                    .map(|(a, _)| *a)
                    .filter(|a| !self.fixed.contains(a)),
            );
            self.udp.set_destinations(destinations);
        }
        for line in lines {
            write!(out, "{line}\r\n")?;
        }
        Ok(())
    }

    fn command(&mut self, command: MavCmd, param1: f32, param2: f32) -> io::Result<()> {
        let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1,
            param2,
            command,
            target_system: self.selected,
            target_component: 1,
            ..Default::default()
        });
        self.udp.send(&msg).map(|_| ())
    }

    /// Acts on `key`; returns false when the operator quits.
    pub fn key(&mut self, key: Key, out: &mut impl Write) -> io::Result<bool> {
        use link::ground::FORCE_DISARM_MAGIC;
        match key {
            Key::Arm => self.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)?,
            Key::Disarm => self.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0)?,
            Key::TakeOff => self.command(MavCmd::MAV_CMD_NAV_TAKEOFF, 0.0, 0.0)?,
            Key::Land => self.command(MavCmd::MAV_CMD_NAV_LAND, 0.0, 0.0)?,
            Key::Kill => self.command(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                0.0,
                FORCE_DISARM_MAGIC,
            )?,
            Key::Select(id) => {
                self.selected = id;
                if id == 0 {
                    write!(out, "talking to all vehicles\r\n")?;
                } else {
                    write!(out, "talking to vehicle {id}\r\n")?;
                }
            }
            Key::Step(direction) => {
                let step = direction.map(|d| d * self.step);
                let ids: Vec<u8> = self
                    .vehicles
                    .keys()
                    .copied()
                    .filter(|id| self.selected == 0 || *id == self.selected)
                    .collect();
                for id in ids {
                    let view = self.vehicles[&id].1;
                    let Some(from) = view.commanded.or(view.target).or(view.position) else {
                        write!(out, "vehicle {id}: no position yet\r\n")?;
                        continue;
                    };
                    let target = [from[0] + step[0], from[1] + step[1], from[2] + step[2]];
                    self.goto(id, target)?;
                    if let Some(v) = self.vehicles.get_mut(&id) {
                        v.1.commanded = Some(target);
                    }
                    write!(
                        out,
                        "vehicle {id}: target ({:.2}, {:.2}, {:.2}) m\r\n",
                        target[0], target[1], target[2]
                    )?;
                }
            }
            Key::Quit => return Ok(false),
        }
        Ok(true)
    }

    /// Sends vehicle `id` the world target `position`.
    pub fn goto(&mut self, id: u8, position: [f64; 3]) -> io::Result<()> {
        let msg = link::ground::set_position_target(id, position, None, self.convention);
        self.udp.send(&msg).map(|_| ())
    }
}

/// Puts a terminal on `fd` into raw mode (keys without Enter, no echo) until dropped.
struct RawMode {
    saved: Option<nix::sys::termios::Termios>,
}

impl RawMode {
    fn enter() -> Self {
        use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
        let stdin = io::stdin();
        let saved = tcgetattr(&stdin).ok();
        if let Some(saved) = &saved {
            let mut raw = saved.clone();
            cfmakeraw(&mut raw);
            let _ = tcsetattr(&stdin, SetArg::TCSANOW, &raw);
        }
        Self { saved }
    }
}

impl Drop for RawMode {
    fn drop(&mut self) {
        if let Some(saved) = &self.saved {
            let _ = nix::sys::termios::tcsetattr(
                io::stdin(),
                nix::sys::termios::SetArg::TCSANOW,
                saved,
            );
        }
    }
}

/// Runs the station on the terminal (raw mode when stdin is one; piped keys work too) until
/// `q`, Ctrl-C or the end of the input.
pub fn run(options: &StationOptions) -> io::Result<()> {
    let mut station = Station::bind(options)?;
    let mut out = io::stdout();
    let _raw = std::io::IsTerminal::is_terminal(&io::stdin()).then(RawMode::enter);
    write!(
        out,
        "ground station on {} — a arm, d disarm, t take off, l land, k KILL, arrows/+/- move the target, 1-9 vehicle, 0 all, q quit\r\n",
        options.listen
    )?;
    let (keys_tx, keys_rx) = mpsc::channel::<Option<Vec<u8>>>();
    std::thread::spawn(move || {
        let mut stdin = io::stdin();
        let mut buf = [0u8; 64];
        loop {
            match stdin.read(&mut buf) {
                Ok(0) | Err(_) => {
                    let _ = keys_tx.send(None);
                    return;
                }
                Ok(n) => {
                    if keys_tx.send(Some(buf[..n].to_vec())).is_err() {
                        return;
                    }
                }
            }
        }
    });
    loop {
        station.poll(&mut out)?;
        out.flush()?;
        match keys_rx.recv_timeout(Duration::from_millis(10)) {
            Ok(Some(bytes)) => {
                for key in decode_keys(&bytes) {
                    if !station.key(key, &mut out)? {
                        return Ok(());
                    }
                }
            }
            // Piped keys: keep showing the vehicles for a moment after the last one.
            Ok(None) => {
                let until = std::time::Instant::now() + Duration::from_secs(2);
                while std::time::Instant::now() < until {
                    station.poll(&mut out)?;
                    std::thread::sleep(Duration::from_millis(10));
                }
                out.flush()?;
                return Ok(());
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use link::dialect::{HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA};
    use link::ground::{CommandRequest, GroundRequest, VehicleCommand};

    #[test]
    fn keys_decode_letters_digits_and_arrows() {
        // F5 (`ESC [ 1 5 ~`) and Ctrl-Up (`ESC [ 1 ; 5 A`) are skipped whole.
        assert_eq!(decode_keys(b"\x1b[15~\x1b[1;5A"), vec![]);
        let keys = decode_keys(b"atlkd\x1b[A\x1b[D+-3q?");
        assert_eq!(
            keys,
            vec![
                Key::Arm,
                Key::TakeOff,
                Key::Land,
                Key::Kill,
                Key::Disarm,
                Key::Step([1.0, 0.0, 0.0]),
                Key::Step([0.0, 1.0, 0.0]),
                Key::Step([0.0, 0.0, 1.0]),
                Key::Step([0.0, 0.0, -1.0]),
                Key::Select(3),
                Key::Quit,
            ]
        );
    }

    /// A fake vehicle (system 2) on loopback: the station learns it from its telemetry, and
    /// its keys arrive as the vehicle's requests.
    #[test]
    fn keys_become_signed_requests_the_vehicle_understands() {
        let key = SigningKey::new([7; 32]).unwrap();
        let mut vehicle = UdpLink::bind(
            "127.0.0.1:0",
            Link::new(LinkConfig::new(key.clone(), 2, 1, 2)),
        )
        .unwrap();
        let options = StationOptions {
            listen: "127.0.0.1:0".parse().unwrap(),
            vehicles: Vec::new(),
            key,
            step: 0.5,
            system_id: 255,
        };
        let mut station = Station::bind(&options).unwrap();
        let station_addr = station.udp.local_addr().unwrap();
        vehicle.set_destinations(vec![station_addr]);
        vehicle
            .send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 3,
                ..Default::default()
            }))
            .unwrap();
        // World (1, 2, 1.5) is NED (1, −2, −1.5).
        vehicle
            .send(&MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                x: 1.0,
                y: -2.0,
                z: -1.5,
                ..Default::default()
            }))
            .unwrap();
        let mut out = Vec::new();
        for _ in 0..200 {
            station.poll(&mut out).unwrap();
            if station
                .vehicles()
                .get(&2)
                .is_some_and(|v| v.1.position.is_some())
            {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(station.vehicles()[&2].1.mode, Some(3));
        assert!(String::from_utf8_lossy(&out).contains("vehicle 2: Flying"));
        for key in decode_keys(b"2a\x1b[A") {
            station.key(key, &mut out).unwrap();
        }
        let mut requests = Vec::new();
        for _ in 0..200 {
            vehicle
                .poll(16, |r, _| {
                    if let Inbound::Other(m) = r.inbound
                        && let Ok(Some(req)) =
                            link::ground::request(&m, 2, (255, 190), WorldConvention::Nwu)
                    {
                        requests.push(req);
                    }
                })
                .unwrap();
            if requests.len() >= 2 {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(matches!(
            requests[0],
            GroundRequest::Command(CommandRequest {
                command: VehicleCommand::Arm,
                from: (255, 190),
                ..
            })
        ));
        // Up arrow: half a metre north of where it was.
        let GroundRequest::Target(t) = &requests[1] else {
            panic!("{:?}", requests[1]);
        };
        assert!((t.position[0] - 1.5).abs() < 1e-6, "{t:?}");
        assert!((t.position[1] - 2.0).abs() < 1e-6 && (t.position[2] - 1.5).abs() < 1e-6);
        assert_eq!(t.yaw, None);
    }
}
