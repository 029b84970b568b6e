//! The pipeline against the simulated hand (issue 3's acceptance): a three-finger grasp of
//! the screwdriver held against gravity, weight balance of the emulated fingertip forces,
//! contact estimation against the simulator's ground truth, and determinism.

use dexlink_common::Vec3;
use dexlink_robot_station::scene::Scene;
use dexlink_sim::{SensorConfig, SimConfig};

/// Grasp with the fixture holding the object, then release it at 1 s.
fn grasp_and_release(sim: SimConfig, push: f64) -> Scene {
    let mut sc = Scene::tripod_screwdriver(sim);
    run_until(&mut sc, 1.0, push, |_, _, _| {});
    let out = sc.lock.output;
    assert_eq!(out.n_grasping, 3, "all three fingers grasp before release");
    sc.release();
    sc
}

fn run_until(
    sc: &mut Scene,
    t: f64,
    push: f64,
    each: impl FnMut(f64, &dexlink_robot_station::control::TickOutput, &Scene),
) {
    sc.run_until(t, push, each).unwrap();
}

#[test]
fn tripod_holds_the_screwdriver_for_ten_seconds_against_gravity() {
    let mut sc = grasp_and_release(SimConfig::default(), 5.0);
    // measured from the moment the fixture lets go: the load transfer counts
    let p_release = sc.sim().reading().object_position_mm;
    let mut worst: f64 = 0.0;
    let mut sag: f64 = 0.0;
    let mut min_grasping = 3;
    let mut fact = [0.0; 3];
    let mut n = 0.0;
    run_until(&mut sc, 11.0, 5.0, |t, out, sc| {
        let d = (sc.sim().reading().object_position_mm - p_release).norm();
        worst = worst.max(d);
        if t < 1.5 {
            sag = sag.max(d);
        }
        min_grasping = min_grasping.min(out.n_grasping);
        if t > 10.0 {
            n += 1.0;
            for (f, o) in out.fingers.iter() {
                fact[f.index()] += o.f_act.dot(&o.normal);
            }
        }
    });
    let fact = fact.map(|x| x / n);
    println!(
        "over the 10 s after the fixture let go the object moved at most {worst:.3} mm \
         (at most {sag:.3} mm in the first 0.5 s, the load transfer); normal forces {fact:.2?} N"
    );
    assert_eq!(min_grasping, 3, "a finger left the grasp");
    assert!(worst < 2.0, "object moved {worst} mm while held");
    // the grasp is at the target strength: mean normal force within 25 % of 3 N
    let mean = fact.iter().sum::<f64>() / 3.0;
    assert!((mean - 3.0).abs() < 0.75, "mean normal force {mean} N");
}

#[test]
fn emulated_fingertip_forces_balance_the_weight() {
    let cfg = SimConfig {
        sensor: SensorConfig::ideal(),
        ..SimConfig::default()
    };
    let mut sc = grasp_and_release(cfg, 5.0);
    let mass = sc.sim().object_mass_kg().unwrap();
    // settle after the load transfer
    run_until(&mut sc, 3.0, 5.0, |_, _, _| {});
    // the fingertip forces on the object, through the emulated sensors as the controller
    // sees them (ideal sensor model: the test is about the wrench rebuilt from the solver)
    let mut sensed = Vec3::zeros();
    let mut m = 0.0;
    run_until(&mut sc, 4.0, 5.0, |_t, out, _sc| {
        for o in out.fingers.as_slice() {
            sensed += o.f_act;
        }
        m += 1.0;
    });
    let sensed = sensed / m;
    let weight = 9.81 * mass;
    let err = (sensed + Vec3::new(0.0, 0.0, -weight)).norm();
    println!(
        "fingertip forces on the object {sensed:.4?} N, weight {weight:.4} N, error {:.2} %",
        100.0 * err / weight
    );
    assert!(
        err < 0.02 * weight,
        "imbalance {err} N against a weight of {weight} N"
    );
}

#[test]
fn contact_estimation_recovers_the_true_contact_point() {
    // default sensor model: bias, noise and filter on
    let mut sc = grasp_and_release(SimConfig::default(), 5.0);
    let mut worst: f64 = 0.0;
    let mut checked = 0;
    run_until(&mut sc, 3.0, 5.0, |t, out, sc| {
        if t > 1.5 {
            for (f, o) in out.fingers.iter() {
                let truth = sc.sim().reading().fingers[f].truth;
                if o.in_contact && truth.in_contact {
                    worst = worst.max((o.contact_point - truth.point_mm).norm());
                    checked += 1;
                }
            }
        }
    });
    println!("worst contact point error {worst:.3} mm over {checked} samples");
    assert!(checked > 900);
    assert!(worst < 0.5, "contact point off by {worst} mm");
}

#[test]
fn two_runs_with_the_same_seed_are_bit_identical() {
    let run = |seed: u64| {
        let mut sc = grasp_and_release(
            SimConfig {
                seed,
                ..SimConfig::default()
            },
            5.0,
        );
        let mut trace = Vec::new();
        run_until(&mut sc, 2.0, 5.0, |_, out, sc| {
            trace.push(sc.sim().state_digest());
            for o in out.fingers.as_slice() {
                trace.push(o.q_cmd[1].to_bits());
                trace.push(o.f_act.x.to_bits());
            }
        });
        trace
    };
    let a = run(7);
    let b = run(7);
    assert_eq!(a.len(), b.len());
    assert!(a == b, "same seed, different trajectories");
    let c = run(8);
    assert!(a != c, "the seed must matter (sensor noise)");
}
