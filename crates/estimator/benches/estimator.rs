//! Step-time benchmarks: 15-state EKF, decoupled 6 + 9 EKF, Madgwick IMU update.
//! Targets (not asserted): EKF-15 ≤ 10 µs, decoupled ≤ 4 µs, Madgwick ≤ 200 ns median.
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use estimator::{DecoupledEkf, Ekf15, EkfSettings, Madgwick, MadgwickSettings, Measurement};
use nalgebra::Vector3;
use std::hint::black_box;
use std::time::Duration;

fn measurement() -> Measurement {
    Measurement {
        position: Some(Vector3::new(0.01, -0.02, 1.0)),
        attitude: Some(Vector3::new(0.001, -0.002, 0.003)),
        rates: Some(Vector3::new(0.01, 0.0, -0.01)),
    }
}

fn benches(c: &mut Criterion) {
    let params = model::Params::default();
    let (x0, u) = model::dynamics::hover(&params, Vector3::new(0.0, 0.0, 1.0), 0.0);
    let y = measurement();
    let mut ekf = Ekf15::new(params, EkfSettings::default(), &x0).unwrap();
    c.bench_function("ekf15_step_with_fix", |b| {
        b.iter(|| black_box(ekf.step(black_box(&u), black_box(&y)).unwrap()))
    });
    let mut dec = DecoupledEkf::new(params, EkfSettings::default(), &x0).unwrap();
    c.bench_function("decoupled_step_with_fix", |b| {
        b.iter(|| black_box(dec.step(black_box(&u), black_box(&y)).unwrap()))
    });
    let mut m = Madgwick::new(MadgwickSettings::default()).unwrap();
    let g = Vector3::new(0.01, -0.02, 0.005);
    let a = Vector3::new(0.1, -0.05, 9.8);
    c.bench_function("madgwick_update_imu", |b| {
        b.iter(|| black_box(m.update_imu(black_box(&g), black_box(&a)).unwrap()))
    });
}

criterion_group! {
    name = group;
    config = Criterion::default().warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(2)).sample_size(50);
    targets = benches
}
criterion_main!(group);
