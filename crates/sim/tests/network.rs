//! The network between vehicles: delays, strategies, packets, schedule, scenario schema.

use model::Pwm;
use sim::{Autopilot, Observation, Packet, Scenario, Strategy, run};

/// Hovers open loop and records what it sees of its peers: (step, [(sender, packet step)]).
struct Recorder {
    seen: Vec<(u64, Vec<(usize, u64)>)>,
    k: u64,
}

impl Autopilot for Recorder {
    type Telemetry = ();
    fn step(&mut self, o: &Observation<'_>) -> (Pwm, ()) {
        self.seen
            .push((self.k, o.peers.iter().map(|p| (p.sender, p.step)).collect()));
        assert!(o.peers.iter().all(|p| p.sender != o.vehicle));
        self.k += 1;
        let hover = model::Params::default().hover_pwm();
        (Pwm::from_element(hover), ())
    }
    fn packet(&self) -> Option<Packet> {
        let mut p = Packet::new(99, 12345, -1.0, model::State::zeros());
        p.len = 1;
        Some(p)
    }
}

fn scenario(network: &str) -> Scenario {
    Scenario::from_toml_str(&format!(
        r#"
name = "net"
duration = 1.0
{network}
[[vehicles]]
initial_position = [0.0, 0.0, 2.0]
[[vehicles.references]]
t = 0.0
position = [0.0, 0.0, 2.0]
[[vehicles]]
initial_position = [1.0, 0.0, 2.0]
[[vehicles.references]]
t = 0.0
position = [1.0, 0.0, 2.0]
"#
    ))
    .unwrap()
}

fn record(s: &Scenario) -> (Vec<Recorder>, sim::RunResult<()>) {
    let mut a: Vec<Recorder> = (0..2)
        .map(|_| Recorder {
            seen: Vec::new(),
            k: 0,
        })
        .collect();
    let r = run(s, &mut a, &mut |_| {}).unwrap();
    (a, r)
}

#[test]
fn decentralized_peers_are_delayed_by_exactly_delay_steps() {
    let s = scenario("[network]\nstrategy = \"decentralized\"\ndelay_steps = 3");
    assert_eq!(s.coordination.network.strategy, Strategy::Decentralized);
    let (a, r) = record(&s);
    for (k, peers) in &a[0].seen {
        if *k < 3 {
            assert!(peers.is_empty(), "{k}: {peers:?}");
        } else {
            assert_eq!(peers, &vec![(1, k - 3)]);
        }
    }
    // The runner stamps the packets: sender and step are its own, whatever the autopilot says.
    let p = &r.vehicles[1].packets;
    assert_eq!(p.len(), r.t.len());
    assert!(
        p.iter()
            .enumerate()
            .all(|(k, p)| p.sender == 1 && p.step == k as u64)
    );
    assert_eq!(p[3].t, r.t[3]);
}

#[test]
fn centralized_peers_are_current_and_none_has_no_peers() {
    let (a, _) = record(&scenario("[network]\nstrategy = \"centralized\""));
    assert!(a[1].seen.iter().all(|(k, p)| p == &vec![(0, *k)]));
    let (a, r) = record(&scenario(""));
    assert!(a[0].seen.iter().all(|(_, p)| p.is_empty()));
    assert!(r.vehicles[0].packets.is_empty());
    assert_eq!(r.metrics.e_f, None);
}

#[test]
fn lossy_jittery_links_repeat_exactly() {
    let s = scenario(
        "seed = 3\n[network]\nstrategy = \"distributed\"\ndelay_steps = 4\njitter_steps = 2\nloss_probability = 0.4",
    );
    let (a, _) = record(&s);
    let (b, _) = record(&s);
    assert_eq!(a[0].seen, b[0].seen);
    // Some packet is older than the nominal delay (a loss or a late one), none newer than 2 steps.
    let ages: Vec<u64> = a[0]
        .seen
        .iter()
        .filter_map(|(k, p)| p.first().map(|(_, s)| k - s))
        .collect();
    assert!(ages.iter().all(|&d| d >= 2));
    assert!(ages.iter().any(|&d| d > 6));
}

#[test]
fn schema_refuses_bad_network_and_formation_naming_the_field() {
    let bad = |extra: &str, field: &str| {
        let text = format!(
            "name = \"x\"\nduration = 1.0\n{extra}\n[[vehicles]]\ninitial_position = [0.0, 0.0, 2.0]\n[[vehicles.references]]\nt = 0.0\nposition = [0.0, 0.0, 2.0]\n[[vehicles]]\ninitial_position = [1.0, 0.0, 2.0]\n[[vehicles.references]]\nt = 0.0\nposition = [1.0, 0.0, 2.0]\n"
        );
        let err = Scenario::from_toml_str(&text).unwrap_err();
        assert!(err.to_string().contains(field), "{extra}: {err}");
    };
    bad("[network]\ndelay = 3", "network.delay");
    bad(
        "[network]\nstrategy = \"decentralized\"\ndelay_steps = 0",
        "network.delay_steps",
    );
    bad(
        "[network]\nloss_probability = 1.0",
        "network.loss_probability",
    );
    bad("[network]\nstrategy = \"psychic\"", "psychic");
    bad(
        "[formation]\ndistances = [[0.0, 1.0]]",
        "formation.distances",
    );
    bad(
        "[formation]\ndistances = [[0.0, 1.0], [2.0, 0.0]]",
        "formation.distances[0][1]",
    );
    bad(
        "[formation]\nside = 1.0\ndistances = [[0.0, 1.0], [1.0, 0.0]]",
        "formation.side",
    );
    bad("[formation]\nside = -1.0", "formation.side");
    bad("[formation]\nradius = 1.0", "formation.radius");
    bad("[planner]\nramp_step = 0.0", "planner.ramp_step");
    bad("[schedule]\nadvance = \"whenever\"", "whenever");
    let ok = Scenario::from_toml_str_with_overrides(
        &std::fs::read_to_string(sim::scenarios_dir().join("formation_targets.toml")).unwrap(),
        &[
            ("network.delay_steps", "12"),
            ("network.prediction_index", "delay_minus_one"),
        ],
    )
    .unwrap();
    assert_eq!(ok.coordination.network.delay_steps, 12);
    let d = ok.coordination.formation.as_ref().unwrap();
    assert!((d[0][2] - 3.4641).abs() < 1e-9);
}
