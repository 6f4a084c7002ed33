//! The control step allocates nothing in steady state (what the real-time control task of the
//! flight binary needs): every shipped scenario, plus the formation under each network strategy,
//! is flown with each [`Agent`] wrapped in an autopilot that counts the heap operations made
//! inside [`Autopilot::step`], [`Autopilot::sense`], [`Autopilot::packet`] and
//! [`Autopilot::formation_reference`] with a counting global allocator (per thread, so the
//! tests of this binary can run in parallel). The first control step and the sensor samples
//! before the first [`WARM_UP`] seconds are not counted (the observer is created on the first
//! sample).
#![allow(unsafe_code)] // the counting global allocator

use flight::Agent;
use flight::config::load_profile;
use sim::{Autopilot, Observation, Packet, Scenario};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The system allocator, counting allocations, reallocations and frees of the current thread.
struct Counting;

thread_local! {
    static HEAP_OPERATIONS: Cell<usize> = const { Cell::new(0) };
}

fn count() {
    // `try_with`: the thread-local may already be gone while a thread exits.
    let _ = HEAP_OPERATIONS.try_with(|c| c.set(c.get() + 1));
}

// SAFETY: every call is forwarded unchanged to `System`; counting touches a const-initialised
// thread-local without destructor, which never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        count();
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn heap_operations() -> usize {
    HEAP_OPERATIONS.with(Cell::get)
}

/// Seconds of each run whose sensor samples are not counted.
const WARM_UP: f64 = 1.0;

/// Heap operations seen in counted calls, and the first call that made one.
#[derive(Default)]
struct Counter {
    operations: Cell<usize>,
    first: Cell<Option<(f64, &'static str)>>,
}

impl Counter {
    /// Runs `f`; if `counted`, adds its heap operations (`what` at time `now` names the call).
    fn watch<R>(&self, counted: bool, now: f64, what: &'static str, f: impl FnOnce() -> R) -> R {
        let before = heap_operations();
        let result = f();
        let n = heap_operations() - before;
        if counted && n > 0 {
            self.operations.set(self.operations.get() + n);
            if self.first.get().is_none() {
                self.first.set(Some((now, what)));
            }
        }
        result
    }
}

/// An [`Agent`] whose calls are counted after the warm-up.
struct Watched {
    agent: Agent,
    /// Time of the last control step (−∞ before the first).
    now: f64,
    /// Control steps counted.
    steps: usize,
    counter: Counter,
}

impl Autopilot for Watched {
    type Telemetry = flight::AgentTelemetry;

    fn step(&mut self, observation: &Observation<'_>) -> (model::Pwm, Self::Telemetry) {
        let counted = self.now > f64::NEG_INFINITY; // all but the first step
        self.now = observation.t;
        self.steps += usize::from(counted);
        let Self { agent, counter, .. } = self;
        counter.watch(counted, observation.t, "step", || agent.step(observation))
    }

    fn sense(&mut self, measurement: &sim::Measurement) {
        let Self {
            agent,
            counter,
            now,
            ..
        } = self;
        counter.watch(*now >= WARM_UP, *now, "sense", || agent.sense(measurement));
    }

    fn packet(&self) -> Option<Packet> {
        self.counter
            .watch(true, self.now, "packet", || self.agent.packet())
    }

    fn formation_reference(&self) -> Option<[f64; 2]> {
        self.counter
            .watch(true, self.now, "formation_reference", || {
                self.agent.formation_reference()
            })
    }
}

/// Flies `scenario` (with `overrides`) and asserts that no counted call touched the heap.
fn assert_no_allocation(scenario: &str, overrides: &[(&str, &str)]) {
    let path = flight::simulate::scenario_path(scenario);
    let scenario = Scenario::load_with_overrides(&path, overrides).expect("scenario");
    let (mut config, _) = load_profile(&scenario.controller_profile).expect("profile");
    config.rate_hz = scenario.controller_rate_hz;
    let mut agents: Vec<Watched> = scenario
        .vehicles
        .iter()
        .map(|v| Watched {
            agent: Agent::new(v.params, config).expect("agent"),
            now: f64::NEG_INFINITY,
            steps: 0,
            counter: Counter::default(),
        })
        .collect();
    sim::run(&scenario, &mut agents, &mut |_| {}).expect("run");
    for (i, a) in agents.iter().enumerate() {
        assert!(a.steps > 0, "{}: vehicle {i} never stepped", scenario.name);
        let (operations, first) = (a.counter.operations.get(), a.counter.first.get());
        assert_eq!(
            operations,
            0,
            "{} {overrides:?}: vehicle {i} made {} heap operations in {} control steps, the first \
             in `{}` at t = {} s",
            scenario.name,
            operations,
            a.steps,
            first.map_or("?", |f| f.1),
            first.map_or(f64::NAN, |f| f.0),
        );
    }
}

#[test]
fn the_counter_sees_an_allocation() {
    let before = heap_operations();
    let v = std::hint::black_box(vec![1u8; 3]);
    drop(v);
    assert_eq!(heap_operations() - before, 2);
}

#[test]
fn every_shipped_scenario_steps_without_allocating() {
    let mut names: Vec<String> = std::fs::read_dir(sim::scenarios_dir())
        .expect("scenarios/")
        .filter_map(|e| {
            let path = e.ok()?.path();
            (path.extension()? == "toml").then(|| path.file_stem()?.to_str().map(String::from))?
        })
        .collect();
    names.sort();
    assert!(names.len() >= 10, "{names:?}");
    for name in &names {
        assert_no_allocation(name, &[]);
    }
}

#[test]
fn every_network_strategy_steps_without_allocating() {
    for strategy in ["none", "decentralized", "distributed", "centralized"] {
        assert_no_allocation(
            "formation_obstacle",
            &[("network.strategy", strategy), ("duration", "15")],
        );
    }
}

#[test]
fn the_flight_profile_steps_without_allocating() {
    // Table 4.4's profile: attitude horizon 10, integrators on.
    assert_no_allocation("x_step_sensors", &[("controller_profile", "flight")]);
}
