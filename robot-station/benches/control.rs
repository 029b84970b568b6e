//! Criterion bench `control`: the full tick and each stage, three fingers, default hand;
//! the full tick of the five-finger hand to show how it scales. Goal (issue 20): the
//! three-finger tick's median under 2 µs.

use criterion::{Criterion, criterion_group, criterion_main};
use dexlink_common::{FingerId, FingerMap, HandModel, Vec3};
use dexlink_robot_station::control::{
    ControlConfig, Controller, TickOutput, constraint, contact, fixture, forces, grasp, ik,
    impedance, iop,
};
use std::hint::black_box;

#[allow(clippy::too_many_lines)] // the benchmark list
fn benches(c: &mut Criterion) {
    let hand = HandModel::default_hand();
    let cfg = ControlConfig::default();
    let mut ctl = Controller::new(hand.clone(), cfg.clone()).unwrap();
    let inputs: Vec<_> = (0..1000).map(|k| fixture::grasp_input(&ctl, k)).collect();
    let mut out = TickOutput::new(3);
    for inp in &inputs[..10] {
        ctl.tick(inp, &mut out);
    }
    let mut k = 10usize;
    c.bench_function("tick/full_3_fingers", |b| {
        b.iter(|| {
            ctl.tick(black_box(&inputs[k % inputs.len()]), &mut out);
            k += 1;
        })
    });

    let hand5 = HandModel::from_toml(dexlink_common::hand::FIVE_FINGER_HAND_TOML).unwrap();
    let mut ctl5 = Controller::new(hand5, cfg.clone()).unwrap();
    let inputs5: Vec<_> = (0..1000).map(|k| fixture::grasp_input(&ctl5, k)).collect();
    let mut out5 = TickOutput::new(5);
    for inp in &inputs5[..10] {
        ctl5.tick(inp, &mut out5);
    }
    let mut k5 = 10usize;
    c.bench_function("tick/full_5_fingers", |b| {
        b.iter(|| {
            ctl5.tick(black_box(&inputs5[k5 % inputs5.len()]), &mut out5);
            k5 += 1;
        })
    });

    // Stages, on the same scene.
    let inp = &inputs[100];
    let th = hand.finger(FingerId::THUMB);
    let w = inp.fingers[FingerId::THUMB].wrench;
    c.bench_function("stage/contact_sensing_x3", |b| {
        b.iter(|| {
            for f in hand.fingers() {
                black_box(contact::sense_sphere(
                    black_box(&inp.fingers[f.id].wrench),
                    &f.sensor_offset,
                    f.contact_radius(),
                ));
            }
        })
    });
    c.bench_function("stage/fk_x3", |b| {
        b.iter(|| {
            for f in hand.fingers() {
                black_box(f.frames(black_box(&inp.fingers[f.id].q)));
            }
        })
    });
    let _ = w;
    let xr = [0, 1, 2].map(|i| {
        hand.finger(FingerId::new(i).unwrap())
            .fk(&fixture::POSE_Q[i])
    });
    let centre = (xr[0] + xr[1] + xr[2]) / 3.0;
    let normals: Vec<Vec3> = xr.iter().map(|x| (centre - x).normalize()).collect();
    c.bench_function("stage/grasp_judge_x3", |b| {
        b.iter(|| {
            for i in 0..3 {
                let p = grasp::penetration(
                    black_box(&inp.fingers.as_slice()[i].x_o),
                    &xr[i],
                    &normals[i],
                );
                black_box(grasp::is_grasping(true, p, 10.0));
            }
        })
    });
    let mut xo = FingerMap::splat(3, Vec3::zeros());
    for i in 0..3 {
        xo.as_mut_slice()[i] = inp.fingers.as_slice()[i].x_o;
    }
    let set = FingerMap::splat(3, true);
    c.bench_function("stage/iop_twice_and_relative", |b| {
        b.iter(|| {
            let a = iop::estimate(black_box(&xo), &set, iop::IopTranslation::Centroid).unwrap();
            let p = iop::estimate(black_box(&xo), &set, iop::IopTranslation::Centroid).unwrap();
            black_box(iop::relative(&a, &p))
        })
    });
    let rel = (nalgebra::Matrix3::identity(), Vec3::new(0.1, 0.0, 0.0));
    c.bench_function("stage/constraint_eq6_eq7_x3", |b| {
        b.iter(|| {
            for i in 0..3 {
                let xp = constraint::iop_target(black_box(&rel), &xr[i]);
                black_box(constraint::constrain(&xo.as_slice()[i], &xp, &normals[i]));
            }
        })
    });
    let mut pts = FingerMap::splat(3, Vec3::zeros());
    let mut nrm = FingerMap::splat(3, Vec3::zeros());
    for i in 0..3 {
        pts.as_mut_slice()[i] = xr[i] + normals[i] * 10.0;
        nrm.as_mut_slice()[i] = normals[i];
    }
    let weight = FingerMap::splat(3, 1.0);
    let mut ff = FingerMap::splat(3, forces::FingerForce::default());
    c.bench_function("stage/grasp_forces", |b| {
        b.iter(|| {
            black_box(forces::equilibrium(
                black_box(&pts),
                &nrm,
                &weight,
                3.0,
                0.5,
                &forces::Load {
                    force: dexlink_common::Vec3::new(0.0, 0.0, 0.6),
                    moment: dexlink_common::Vec3::zeros(),
                },
                &mut ff,
            ))
        })
    });
    c.bench_function("stage/admittance_x3", |b| {
        b.iter(|| {
            for i in 0..3 {
                black_box(forces::admittance(
                    black_box(&xr[i]),
                    &normals[i],
                    &Vec3::zeros(),
                    1.0,
                    8.0,
                ));
            }
        })
    });
    // IK as in the loop: warm start from the previous solution, target moved 0.2 mm.
    c.bench_function("stage/ik_warm_x3", |b| {
        b.iter(|| {
            for f in hand.fingers() {
                let q = fixture::POSE_Q[f.id.index()];
                let target = f.fk(&q) + Vec3::new(0.2, -0.1, 0.1);
                black_box(ik::solve(f, black_box(&target), &q, &cfg.ik));
            }
        })
    });
    // The two IK methods alone (the loop's `ik::solve` takes the closed form where it can).
    let targets = [0, 1, 2].map(|i| {
        let f = hand.finger(FingerId::new(i).unwrap());
        f.fk(&fixture::POSE_Q[i]) + Vec3::new(0.2, -0.1, 0.1)
    });
    c.bench_function("stage/ik_closed_form_x3", |b| {
        b.iter(|| {
            for f in hand.fingers() {
                let q = fixture::POSE_Q[f.id.index()];
                black_box(ik::analytic(
                    f,
                    black_box(&targets[f.id.index()]),
                    &q,
                    &cfg.ik,
                ));
            }
        })
    });
    c.bench_function("stage/ik_levenberg_marquardt_x3", |b| {
        b.iter(|| {
            for f in hand.fingers() {
                let q = fixture::POSE_Q[f.id.index()];
                black_box(ik::solve_lm(
                    f,
                    black_box(&targets[f.id.index()]),
                    &q,
                    &cfg.ik,
                ));
            }
        })
    });
    c.bench_function("stage/impedance_x3", |b| {
        b.iter(|| {
            for f in hand.fingers() {
                black_box(impedance::torques(
                    &cfg.impedance,
                    black_box(&[0.1, 0.6, 0.6]),
                    &[0.0, 0.5, 0.5],
                    &[0.0; 3],
                    &f.torque_limits,
                ));
            }
        })
    });
    let _ = th;
}

criterion_group!(control, benches);
criterion_main!(control);
