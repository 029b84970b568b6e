//! Issue 4's acceptance items that the simulation meets, asserted on real trials (the misses
//! are reported in the closing note with their figures, not asserted away).

use dexlink_lab::experiment::{Method, run_trial, summarize};
use dexlink_lab::operator::{RELEASE_S, TASK_START_S, Task};
use dexlink_robot_station::sim::ObjectSpec;

#[test]
fn in_grasp_constraint_keeps_xg_on_the_surface_and_beats_the_baseline() {
    let spec = ObjectSpec::load("screwdriver").unwrap();
    let m = summarize(&[run_trial(Task::InGrasp, &spec, 1, Method::Proposed).unwrap()]);
    let b = summarize(&[run_trial(Task::InGrasp, &spec, 1, Method::Baseline).unwrap()]);
    // the operator pushes 10 mm or more into the grip, the constraint keeps x_g within 2 mm
    assert!(
        m.xo_penetration_max_mm >= 10.0,
        "P(x_o) max {}",
        m.xo_penetration_max_mm
    );
    assert!(
        m.xg_penetration_min_mm >= -2.0 && m.xg_penetration_max_mm <= 2.0,
        "P(x_g) {}..{}",
        m.xg_penetration_min_mm,
        m.xg_penetration_max_mm
    );
    // the baseline follows the same trajectory and misses the rotation by 10 deg or more
    assert!(
        (m.command - b.command).abs() < 1e-9,
        "same operator trajectory for both methods"
    );
    assert!(
        b.steady_state_error_mean >= 10.0,
        "baseline error {}",
        b.steady_state_error_mean
    );
    assert!(m.steady_state_error_mean < b.steady_state_error_mean);
    assert_eq!(m.successes, 1);
    // and `lab suite`'s acceptance checks read the same figures as met
    let checks = dexlink_lab::acceptance::checks(Task::InGrasp, "screwdriver", &m, &b);
    assert_eq!(checks.len(), 4);
    for c in &checks {
        assert!(c.met, "{c:?}");
    }
}

#[test]
fn sliding_passes_the_tangential_motion_and_keeps_xg_on_the_surface() {
    let spec = ObjectSpec::load("screwdriver").unwrap();
    let m = summarize(&[run_trial(Task::Sliding, &spec, 2, Method::Proposed).unwrap()]);
    assert!(
        m.xo_penetration_max_mm >= 10.0,
        "P(x_o) max {}",
        m.xo_penetration_max_mm
    );
    assert!(
        m.xg_penetration_min_mm >= -2.0 && m.xg_penetration_max_mm <= 2.0,
        "P(x_g) {}..{}",
        m.xg_penetration_min_mm,
        m.xg_penetration_max_mm
    );
    assert!(m.command > 8.0, "the pinch slid {} mm", m.command);
    assert_eq!(m.successes, 1);
}

#[test]
fn the_same_seed_gives_the_same_trial() {
    let spec = ObjectSpec::load("screwdriver").unwrap();
    let a = run_trial(Task::Gaiting, &spec, 3, Method::Proposed).unwrap();
    let b = run_trial(Task::Gaiting, &spec, 3, Method::Proposed).unwrap();
    assert_eq!(
        serde_json::to_string(&a).unwrap(),
        serde_json::to_string(&b).unwrap()
    );
    assert!(
        a.phases.iter().all(|p| p.reached),
        "the index joins the grasp"
    );
}

#[test]
fn a_thumb_middle_pinch_keeps_the_grip_level() {
    // The pinch holds the grip by two fingertip contacts; the gravity moment of the shaft
    // about the pinch line is carried by torsional friction at the pads. (With torsion
    // capped by the fingertip's own inertia, the grip swung 54 deg within 0.4 s.)
    let spec = ObjectSpec::load("screwdriver").unwrap();
    let r = run_trial(Task::InGrasp, &spec, 1, Method::Proposed).unwrap();
    let tilt = |s: &dexlink_lab::experiment::Sample| -> f64 {
        // the grip's axis is the object's z axis; its elevation above the palm's x-y plane
        s.object_rotation[2][2]
            .clamp(-1.0, 1.0)
            .asin()
            .to_degrees()
            .abs()
    };
    let held: f64 = r
        .samples
        .iter()
        .filter(|s| s.t > RELEASE_S && s.t < TASK_START_S + 0.3)
        .map(tilt)
        .fold(0.0, f64::max);
    let all: f64 = r.samples.iter().map(tilt).fold(0.0, f64::max);
    println!("grip tilt: {held:.2} deg while held, {all:.2} deg over the whole trial");
    assert!(held < 3.0, "the grip tilted {held} deg in the pinch");
    assert!(all < 20.0, "the grip tilted {all} deg during the rotation");
    // the grasp leans on nothing without a sensor (palm, phalanges)
    let unsensed = r.samples.iter().map(|s| s.unsensed_n).fold(0.0, f64::max);
    assert!(unsensed < 0.5, "unsensed contact force {unsensed} N");
}

#[test]
fn a_recorded_trajectory_replays_through_its_csv() {
    use dexlink_lab::experiment::{Trajectory, default_control, record_trajectory, replay_trial};
    let spec = ObjectSpec::load("screwdriver").unwrap();
    let c = default_control();
    let traj = record_trajectory(Task::InGrasp, &spec, 4, &c).unwrap();
    let text = traj.to_csv("test recording");
    let back = Trajectory::from_csv(&text, &dexlink_common::HandModel::default_hand()).unwrap();
    assert_eq!(back.frames.len(), traj.frames.len());
    for (a, b) in traj.frames.iter().zip(&back.frames) {
        for i in 0..3 {
            // the CSV keeps 4 decimals of a millimetre
            assert!((a.as_slice()[i].x_o - b.as_slice()[i].x_o).norm() < 1e-3);
        }
    }
    let direct = replay_trial(Task::InGrasp, &spec, 4, Method::Proposed, &c, &traj).unwrap();
    let via_csv = replay_trial(Task::InGrasp, &spec, 4, Method::Proposed, &c, &back).unwrap();
    let (a, b) = (&direct.phases[0], &via_csv.phases[0]);
    assert!(
        (a.command - b.command).abs() < 0.05,
        "{} vs {}",
        a.command,
        b.command
    );
    assert!(
        (a.steady_state_error - b.steady_state_error).abs() < 0.3,
        "{} vs {}",
        a.steady_state_error,
        b.steady_state_error
    );
    // and the replay with the proposed method is the recording run itself (deterministic)
    let again = replay_trial(Task::InGrasp, &spec, 4, Method::Proposed, &c, &traj).unwrap();
    assert_eq!(
        serde_json::to_string(&direct).unwrap(),
        serde_json::to_string(&again).unwrap()
    );
}
