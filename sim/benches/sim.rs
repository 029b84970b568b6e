//! Criterion bench `sim`: simulated seconds per wall second.
//!
//! - `hold_1s_with_controller`: one simulated second (250 control ticks) of the full hand
//!   holding the screwdriver, the station's controller in the loop; its median is the inverse
//!   of the real-time factor (goal, issue 20: at least 50x, i.e. at most 20 ms).
//! - `hold_1s_physics_only`: the same second with the joint targets frozen (no controller).
//!
//! Settings are the simulator defaults (printed at start): 4 ms control period, physics
//! substeps and solver iterations as in `SimConfig::default()`.

use criterion::{Criterion, criterion_group, criterion_main};
use dexlink_robot_station::scene::Scene;
use dexlink_robot_station::sim::SimConfig;
use std::time::Duration;

fn benches(c: &mut Criterion) {
    let cfg = SimConfig::default();
    eprintln!(
        "sim settings: control dt {} ms, {} physics substeps ({} ms), {} solver iterations, contact {} Hz / damping ratio {}",
        cfg.control_dt_s * 1e3,
        cfg.substeps,
        cfg.control_dt_s * 1e3 / cfg.substeps as f64,
        cfg.solver_iterations,
        cfg.contact_hz,
        cfg.contact_damping_ratio
    );
    let mut g = c.benchmark_group("sim");
    g.sample_size(20)
        .measurement_time(Duration::from_secs(8))
        .warm_up_time(Duration::from_secs(2));
    let mut sc = Scene::held_tripod_screwdriver(SimConfig::default()).unwrap();
    g.bench_function("hold_1s_with_controller", |b| {
        b.iter(|| {
            let t_end = sc.time_s() + 1.0;
            sc.run_until(t_end, 5.0, |_, _, _| {}).unwrap();
        })
    });
    let mut sc = Scene::held_tripod_screwdriver(SimConfig::default()).unwrap();
    let cmd = sc.frozen_command();
    g.bench_function("hold_1s_physics_only", |b| {
        b.iter(|| {
            for _ in 0..250 {
                sc.lock.driver.sim.step(&cmd).unwrap();
            }
        })
    });
    g.finish();
}

criterion_group!(sim, benches);
criterion_main!(sim);
