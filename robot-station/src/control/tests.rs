//! Properties of the whole tick, driven through `Controller::tick` with synthetic, consistent
//! sensor data: joint angles give `x_r` by FK, and each fingertip wrench is a pure pushing
//! force along a chosen contact normal, so contact sensing recovers that normal exactly.

use super::*;
use dexlink_common::FingerId;
use dexlink_common::HandModel;
use proptest::prelude::*;

const FN: f64 = 2.0; // normal force in the synthetic wrenches, N

/// Mid-flexion pose of the default hand (all tips under the palm, facing each other).
fn pose_q() -> [[f64; 3]; 3] {
    [[0.0, 0.5, 0.5], [0.0, 0.6, 0.6], [0.0, 0.6, 0.6]]
}

fn controller() -> Controller {
    controller_with(ControlConfig::default())
}

fn controller_with(cfg: ControlConfig) -> Controller {
    Controller::new(HandModel::default_hand(), cfg).unwrap()
}

/// Wrench in finger `f`'s sensor frame for a contact with normal `n` (palm frame, toward the
/// object) and normal force `fn_`.
fn wrench_for(c: &Controller, f: FingerId, q: &[f64; 3], n: &Vec3, fn_: f64) -> Wrench {
    let m = c.hand().finger(f);
    let rs = m.sensor_rotation(q);
    let n_s = rs.transpose() * n;
    let force = -n_s * fn_;
    let point = m.sensor_offset + n_s * m.contact_radius();
    Wrench {
        force,
        torque: point.cross(&force),
    }
}

/// Build a tick input: `normals[i] = Some(n)` puts finger i in contact with normal n.
fn input(c: &Controller, t: u64, x_o: &[Vec3; 3], normals: &[Option<Vec3>; 3]) -> TickInput {
    let q = pose_q();
    let mut fingers = FingerMap::splat(3, FingerInput::default());
    for i in 0..3 {
        let f = FingerId::new(i).unwrap();
        fingers[f] = FingerInput {
            x_o: x_o[i],
            x_o_valid: true,
            q_o: None,
            q: q[i],
            qd: [0.0; 3],
            wrench: normals[i]
                .map(|n| wrench_for(c, f, &q[i], &n, FN))
                .unwrap_or_default(),
        };
    }
    TickInput {
        time_ns: t,
        fingers,
    }
}

fn x_r(c: &Controller) -> [Vec3; 3] {
    let q = pose_q();
    [0, 1, 2].map(|i| c.hand().finger(FingerId::new(i).unwrap()).fk(&q[i]))
}

/// Normals pointing from each fingertip to the centre of the three (a convex object between).
fn inward_normals(xr: &[Vec3; 3]) -> [Option<Vec3>; 3] {
    let c = (xr[0] + xr[1] + xr[2]) / 3.0;
    [0, 1, 2].map(|i| Some((c - xr[i]).normalize()))
}

fn run(c: &mut Controller, t: u64, x_o: &[Vec3; 3], normals: &[Option<Vec3>; 3]) -> TickOutput {
    let mut out = TickOutput::new(3);
    let inp = input(c, t, x_o, normals);
    c.tick(&inp, &mut out);
    out
}

fn fo(out: &TickOutput, i: usize) -> &FingerOutput {
    &out.fingers[FingerId::new(i).unwrap()]
}

fn vec3() -> impl Strategy<Value = Vec3> {
    [-8.0f64..8.0, -8.0f64..8.0, -8.0f64..8.0].prop_map(Vec3::from)
}

proptest! {
    #[test]
    fn xg_on_the_iop_surface_and_xg_minus_xo_along_n(
        push0 in [0.0f64..6.0, 0.0f64..6.0, 0.0f64..6.0], d in [vec3(), vec3(), vec3()],
    ) {
        let mut c = controller();
        let xr = x_r(&c);
        let nr = inward_normals(&xr);
        let x0 = [0, 1, 2].map(|i| xr[i] + nr[i].unwrap() * push0[i]);
        let out0 = run(&mut c, 0, &x0, &nr);
        prop_assert_eq!(out0.n_grasping, 3);
        let x1 = [0, 1, 2].map(|i| x0[i] + d[i]);
        let out = run(&mut c, 4_000_000, &x1, &nr);
        for i in 0..3 {
            let o = fo(&out, i);
            if !o.grasping { continue; }
            let n = o.n_g;
            prop_assert!((n.norm() - 1.0).abs() < 1e-9, "eq. 7 normal {:?}", n);
            prop_assert!(((o.x_g - o.x_p).dot(&n)).abs() < 1e-9, "(x_g − x_p)·n = {}", (o.x_g - o.x_p).dot(&n));
            prop_assert!((o.x_g - o.x_o).cross(&n).norm() < 1e-9, "x_g − x_o not along n");
        }
    }

    #[test]
    fn translated_pinch_keeps_xg_minus_xo(push0 in [0.0f64..6.0, 0.0f64..6.0, 0.0f64..6.0], d in vec3()) {
        let mut c = controller();
        let xr = x_r(&c);
        let nr = inward_normals(&xr);
        let x0 = [0, 1, 2].map(|i| xr[i] + nr[i].unwrap() * push0[i]);
        let out0 = run(&mut c, 0, &x0, &nr);
        let x1 = [0, 1, 2].map(|i| x0[i] + d);
        let out1 = run(&mut c, 4_000_000, &x1, &nr);
        // a translation that pulls a finger beyond the release threshold releases it
        prop_assume!(out1.n_grasping == 3);
        for i in 0..3 {
            let before = fo(&out0, i).x_g - fo(&out0, i).x_o;
            let after = fo(&out1, i).x_g - fo(&out1, i).x_o;
            prop_assert!((after - before).norm() < 1e-9);
        }
    }

    #[test]
    fn squeeze_leaves_every_xg_on_its_virtual_surface(alpha in 0.0f64..0.5) {
        let mut c = controller();
        let xr = x_r(&c);
        let nr = inward_normals(&xr);
        let out0 = run(&mut c, 0, &xr, &nr);
        prop_assert_eq!(out0.n_grasping, 3);
        let centre = (xr[0] + xr[1] + xr[2]) / 3.0;
        // each finger pushed along its normal toward the centre; centroid and R unchanged
        let x1 = [0, 1, 2].map(|i| xr[i] + (centre - xr[i]) * alpha);
        let out1 = run(&mut c, 4_000_000, &x1, &nr);
        for i in 0..3 {
            let o = fo(&out1, i);
            prop_assert!(o.p_xo > 0.0 || alpha == 0.0);
            prop_assert!(o.p_xg.abs() < 1e-9, "P(x_g) = {}", o.p_xg);
        }
    }

    #[test]
    fn one_finger_pushing_a_two_finger_pinch_translates_it(delta in -6.0f64..6.0) {
        let mut c = controller();
        let xr = x_r(&c);
        let e = (xr[2] - xr[0]).normalize(); // thumb → middle
        let normals = [Some(e), None, Some(-e)];
        let out0 = run(&mut c, 0, &xr, &normals);
        prop_assert!(fo(&out0, 0).grasping && fo(&out0, 2).grasping && !fo(&out0, 1).grasping);
        let gap0 = (fo(&out0, 2).x_g - fo(&out0, 0).x_g).norm();
        let mut x1 = xr;
        x1[0] += e * delta; // the thumb alone pushes along its normal
        let out1 = run(&mut c, 4_000_000, &x1, &normals);
        let gap1 = (fo(&out1, 2).x_g - fo(&out1, 0).x_g).norm();
        prop_assert!((gap1 - gap0).abs() < 1e-9, "gap {} -> {}", gap0, gap1);
        // and the pinch moved by half the push, as a whole
        prop_assert!((fo(&out1, 0).x_g - fo(&out0, 0).x_g - e * (delta / 2.0)).norm() < 1e-9);
    }

    #[test]
    fn pivoting_lets_the_finger_move_toward_the_surface(angle in 0.02f64..0.3) {
        // Fig. 4 (bottom): the index turns the object about the thumb-middle axis. Its
        // command moves along its own normal, into the virtual surface, and must pass.
        let mut c = controller();
        let xr = x_r(&c);
        let axis = (xr[2] - xr[0]).normalize();
        let arm = {
            let v = xr[1] - xr[0];
            v - axis * v.dot(&axis)
        };
        // normal of the index: along the direction the rotation moves it
        let n_in = axis.cross(&arm).normalize();
        let mut normals = inward_normals(&xr);
        normals[1] = Some(n_in);
        let out0 = run(&mut c, 0, &xr, &normals);
        prop_assert_eq!(out0.n_grasping, 3);
        let rot = *nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle).matrix();
        let x1 = [0, 1, 2].map(|i| xr[0] + rot * (xr[i] - xr[0]));
        let out1 = run(&mut c, 4_000_000, &x1, &normals);
        let o = fo(&out1, 1);
        prop_assert!((o.x_g - o.x_o).norm() < 1e-9, "pivoting command constrained by {}", (o.x_g - o.x_o).norm());
        prop_assert!(o.p_xg > 0.0, "index should move toward the surface, P(x_g) = {}", o.p_xg);
    }
}

#[test]
fn joining_finger_does_not_move_the_others() {
    let mut c = controller();
    let xr = x_r(&c);
    let nr = inward_normals(&xr);
    let pinch = [nr[0], None, nr[2]];
    // thumb and middle pinch, pushed 5 mm in
    let x0 = [
        xr[0] + nr[0].unwrap() * 5.0,
        xr[1],
        xr[2] + nr[2].unwrap() * 5.0,
    ];
    let a = run(&mut c, 0, &x0, &pinch);
    let b = run(&mut c, 4_000_000, &x0, &pinch);
    assert_eq!(a.n_grasping, 2);
    // the index touches: the set becomes {th, in, mi}
    let j = run(&mut c, 8_000_000, &x0, &nr);
    assert_eq!(j.n_grasping, 3);
    assert!(fo(&j, 1).joined);
    assert_eq!(
        fo(&j, 1).x_p,
        xr[1],
        "footnote 2: x_p = x_r at initial contact"
    );
    for i in [0, 2] {
        assert!(
            (fo(&j, i).x_g - fo(&b, i).x_g).norm() < 1e-9,
            "finger {i} jumped"
        );
    }
    // and leaving: the index lifts off (no wrench, command pulled back 20 mm)
    let mut x1 = x0;
    x1[1] -= nr[1].unwrap() * 20.0;
    let l = run(&mut c, 12_000_000, &x1, &pinch);
    assert_eq!(l.n_grasping, 2);
    assert_eq!(fo(&l, 1).x_g, x1[1], "released finger passes x_o through");
    for i in [0, 2] {
        assert!(
            (fo(&l, i).x_g - fo(&b, i).x_g).norm() < 1e-9,
            "finger {i} jumped on leave"
        );
    }
}

/// A finger that touches for one tick and then loses its contact stays grasping through
/// the contact grace, but its force share does not grow there: the others are not asked to
/// balance a force it is not applying. It ramps on once its contact is measured again.
#[test]
fn a_one_tick_tap_does_not_ramp_a_force_share_in() {
    let mut c = controller();
    let xr = x_r(&c);
    let nr = inward_normals(&xr);
    let pinch = [nr[0], None, nr[2]];
    let step = 0.004 / c.config().force_ramp_s;
    let mut t = 0u64;
    for _ in 0..50 {
        run(&mut c, t, &xr, &pinch);
        t += 4_000_000;
    }
    // the tap
    let tap = run(&mut c, t, &xr, &nr);
    t += 4_000_000;
    assert!(fo(&tap, 1).grasping && fo(&tap, 1).in_contact);
    let w_tap = fo(&tap, 1).force_weight;
    assert!((w_tap - step).abs() < 1e-9, "first tick's share {w_tap}");
    // ten ticks (40 ms) of the grace without a contact: grasping, share held
    for _ in 0..10 {
        let o = run(&mut c, t, &xr, &pinch);
        t += 4_000_000;
        assert!(fo(&o, 1).grasping && !fo(&o, 1).in_contact);
        assert!(
            (fo(&o, 1).force_weight - w_tap).abs() < 1e-12,
            "share {} during the grace",
            fo(&o, 1).force_weight
        );
    }
    // the contact back: it ramps on from there
    let o = run(&mut c, t, &xr, &nr);
    assert!((fo(&o, 1).force_weight - 2.0 * step).abs() < 1e-9);
}

/// Thumb and middle hold; the index touches for `touch` ticks, then moves 1 mm per tick
/// along e_x (the IOP's orientation stays: only its translation can change) for ten ticks,
/// in contact if `touching`, else without one, within its grace. Returns how far the
/// thumb's x_g moved meanwhile, mm.
fn thumb_travel_after_index_touch(settle_s: f64, touch: usize, touching: bool) -> f64 {
    let mut c = controller_with(ControlConfig {
        iop_translation: IopTranslation::Index,
        iop_index_settle_s: settle_s,
        ..ControlConfig::default()
    });
    let xr = x_r(&c);
    let nr = inward_normals(&xr);
    let pinch = [nr[0], None, nr[2]];
    let mut t = 0u64;
    for _ in 0..50 {
        run(&mut c, t, &xr, &pinch);
        t += 4_000_000;
    }
    for _ in 0..touch {
        let o = run(&mut c, t, &xr, &nr);
        t += 4_000_000;
        assert!(fo(&o, 1).grasping && fo(&o, 1).in_contact);
    }
    let e_x = ((xr[0] + xr[1] + xr[2]) / 3.0 - xr[0]).normalize();
    let mut x = xr;
    let before = run(&mut c, t, &x, &pinch);
    t += 4_000_000;
    let mut last = before;
    for _ in 0..10 {
        x[1] += e_x;
        last = run(&mut c, t, &x, if touching { &nr } else { &pinch });
        t += 4_000_000;
        assert!(fo(&last, 1).grasping && fo(&last, 1).in_contact == touching);
    }
    (fo(&last, 0).x_g - fo(&before, 0).x_g).norm()
}

#[test]
fn an_index_that_only_touched_does_not_carry_the_grasp_with_its_approach() {
    // the paper's d_k = x_o^in on every tick: a one-tick tap, then the index's approach
    // drags the thumb about 1 mm per tick (e_x points from the thumb to the centre, along
    // its normal)
    let paper = thumb_travel_after_index_touch(0.0, 1, false);
    assert!(
        paper > 5.0,
        "paper's translation: the thumb moved {paper} mm"
    );
    // settled after 20 ms of measured contact: after a one-tick tap the index, held by its
    // grace alone, leaves the translation with thumb and middle, and its motion does not
    // move them
    let tap = thumb_travel_after_index_touch(0.02, 1, false);
    assert!(tap < 1e-6, "after a tap the thumb moved {tap} mm");
    // four ticks (16 ms) are not yet settled, five are: then the index drives the IOP
    // translation through its grace, as in the paper
    let four = thumb_travel_after_index_touch(0.02, 4, false);
    assert!(
        four < 1e-6,
        "after 16 ms of contact the thumb moved {four} mm"
    );
    let five = thumb_travel_after_index_touch(0.02, 5, false);
    assert!(
        (five - paper).abs() < 0.05 * paper,
        "settled: {five} mm, the paper's {paper} mm"
    );
    // an index whose contact is measured drives it on every tick, settled or not
    let touching = thumb_travel_after_index_touch(0.02, 1, true);
    let touching_paper = thumb_travel_after_index_touch(0.0, 1, true);
    assert!(touching_paper > 5.0, "{touching_paper} mm");
    assert!(
        (touching - touching_paper).abs() < 1e-9,
        "in contact: {touching} mm, the paper's {touching_paper} mm"
    );
}

#[test]
fn release_threshold_releases_a_finger() {
    let mut c = controller();
    let xr = x_r(&c);
    let nr = inward_normals(&xr);
    let mut x = xr;
    x[1] -= nr[1].unwrap() * 9.0;
    let o = run(&mut c, 0, &x, &nr);
    assert!(fo(&o, 1).grasping, "9 mm outside is within m = 10 mm");
    x[1] -= nr[1].unwrap() * 2.0;
    let o = run(&mut c, 4_000_000, &x, &nr);
    assert!(!fo(&o, 1).grasping, "11 mm outside releases");
    assert_eq!(c.counters.releases, 1);
}

#[test]
fn gaiting_ramps_forces_instead_of_stepping() {
    // the internal grasp forces alone: these synthetic normal forces do not balance, and
    // load compensation would (rightly) carry their net as a load
    let mut c = controller_with(ControlConfig {
        load_compensation_s: 0.0,
        ..ControlConfig::default()
    });
    let xr = x_r(&c);
    let nr = inward_normals(&xr);
    let pinch = [nr[0], None, nr[2]];
    let mut prev = run(&mut c, 0, &xr, &pinch);
    for k in 1..100u64 {
        let normals = if k < 50 { pinch } else { nr };
        let o = run(&mut c, k * 4_000_000, &xr, &normals);
        for i in 0..3 {
            let step = (fo(&o, i).f_cmd - fo(&prev, i).f_cmd).norm();
            assert!(step < 0.35, "tick {k} finger {i}: force step {step} N");
        }
        prev = o;
    }
    // after the ramp the three share the target strength, in equilibrium
    let sum: Vec3 = (0..3).map(|i| fo(&prev, i).f_cmd).sum();
    // mean normal component is the target strength
    let mean = (0..3)
        .map(|i| fo(&prev, i).f_cmd.dot(&fo(&prev, i).normal))
        .sum::<f64>()
        / 3.0;
    assert!(sum.norm() < 1e-9);
    assert!((mean - 3.0).abs() < 1e-9);
}

#[test]
fn modes_differ_where_they_should() {
    let xr = {
        let c = controller();
        x_r(&c)
    };
    let nr = inward_normals(&xr);
    // a squeeze toward the centre (IOP unchanged), P(x_o) of several mm
    let centre = (xr[0] + xr[1] + xr[2]) / 3.0;
    let x = [0, 1, 2].map(|i| xr[i] + (centre - xr[i]) * 0.2);
    let mut proposed = controller();
    let mut free = controller();
    free.set_mode(ControlMode::NoConstraint);
    let mut base = controller();
    base.set_mode(ControlMode::Baseline);
    for c in [&mut proposed, &mut free, &mut base] {
        run(c, 0, &xr, &nr);
    }
    let p = run(&mut proposed, 4_000_000, &x, &nr);
    let f = run(&mut free, 4_000_000, &x, &nr);
    let b = run(&mut base, 4_000_000, &x, &nr);
    for i in 0..3 {
        assert!(
            fo(&p, i).p_xg.abs() < 1e-9,
            "proposed keeps x_g on the surface"
        );
        assert!(
            (fo(&f, i).x_g - x[i]).norm() < 1e-12,
            "no-constraint passes x_o"
        );
        assert!(
            (fo(&b, i).x_cmd - x[i]).norm() < 1e-12,
            "baseline follows the operator"
        );
        assert!(fo(&p, i).p_xo > 3.0);
        // the grasp-force path acts through admittance in both force modes, not in the baseline
        assert!(fo(&f, i).f_cmd.norm() > 0.0);
        assert!((fo(&f, i).x_cmd - fo(&f, i).x_g).norm() > 1e-3);
        assert!((fo(&p, i).x_cmd - fo(&p, i).x_g).norm() > 1e-3);
    }
}

#[test]
fn invalid_and_non_finite_commands_hold_the_last_one() {
    let mut c = controller();
    let xr = x_r(&c);
    let nr = [None, None, None];
    let a = run(&mut c, 0, &xr, &nr);
    let mut inp = input(&c, 4_000_000, &xr, &nr);
    inp.fingers[FingerId::INDEX].x_o = Vec3::new(f64::NAN, 0.0, 0.0);
    let mut out = TickOutput::new(3);
    c.tick(&inp, &mut out);
    assert_eq!(out.fingers[FingerId::INDEX].x_o, fo(&a, 1).x_o);
    assert!(
        out.fingers
            .as_slice()
            .iter()
            .all(|o| o.tau.iter().all(|t| t.is_finite()))
    );
    assert_eq!(c.counters.held_invalid_xo, 1);
}

#[test]
fn default_config_file_parses_and_bad_ones_are_refused() {
    let text = include_str!("../../config/station.toml");
    let cfg = crate::settings::StationSettings::from_toml(text)
        .unwrap()
        .control;
    assert_eq!(cfg, ControlConfig::default());
    assert!(ControlConfig::from_toml("release_threshold_mm = -1.0").is_err());
    assert!(ControlConfig::from_toml("no_such_field = 1").is_err());
}

/// Load compensation: the net wrench the grasping fingers measure is carried by the force
/// commands after a few time constants, it is bounded, and it is gone once the grasp ends.
#[test]
fn load_compensation_carries_the_measured_load_and_is_bounded() {
    let mut c = controller();
    let tau = c.config().load_compensation_s;
    let xr = x_r(&c);
    let nr = inward_normals(&xr);
    // the measured fingertip forces: along the normals, plus a shared upward push
    let lift = Vec3::new(0.0, 0.0, 0.3);
    let q = pose_q();
    let measured = |c: &Controller, up: Vec3| {
        let mut inp = input(c, 0, &xr, &nr);
        for i in 0..3 {
            let f = FingerId::new(i).unwrap();
            let m = c.hand().finger(f);
            let rs = m.sensor_rotation(&q[i]);
            let w = &mut inp.fingers[f].wrench;
            let p = m.sensor_offset + rs.transpose() * nr[i].unwrap() * m.contact_radius();
            // force on the fingertip is minus the force on the object
            w.force -= rs.transpose() * up;
            w.torque = p.cross(&w.force);
        }
        inp
    };
    let mut out = TickOutput::new(3);
    let mut net_meas = Vec3::zeros();
    let ticks = (10.0 * tau / 0.004) as u64;
    for k in 0..ticks {
        let mut inp = measured(&c, lift);
        inp.time_ns = k * 4_000_000;
        c.tick(&inp, &mut out);
        net_meas = (0..3).map(|i| fo(&out, i).f_act).sum();
    }
    assert_eq!(out.n_grasping, 3);
    let net_cmd: Vec3 = (0..3).map(|i| fo(&out, i).f_cmd).sum();
    assert!(
        (out.load.force - net_meas).norm() < 1e-3 * net_meas.norm(),
        "load {} vs measured {net_meas}",
        out.load.force
    );
    assert!(
        (net_cmd - out.load.force).norm() < 1e-6,
        "commands carry the load"
    );
    // a load beyond the bound (something outside pushes hard) is capped
    for k in ticks..2 * ticks {
        let mut inp = measured(&c, Vec3::new(0.0, 0.0, 10.0));
        inp.time_ns = k * 4_000_000;
        c.tick(&inp, &mut out);
    }
    assert!(out.load.force.norm() <= c.config().load_max_n + 1e-9);
    assert!(out.load.force.norm() > 0.99 * c.config().load_max_n);
    // no grasp, no load
    for k in 2 * ticks..3 * ticks {
        let mut inp = input(&c, 0, &xr, &[None, None, None]);
        inp.time_ns = k * 4_000_000;
        c.tick(&inp, &mut out);
    }
    assert_eq!(out.n_grasping, 0);
    assert!(
        out.load.force.norm() < 1e-3,
        "load {} after the grasp",
        out.load.force
    );
}

/// Integral admittance: a pinch that measures more normal force than commanded backs off
/// along the normals, at the configured rate, and never further than the bound.
#[test]
fn integral_admittance_removes_an_internal_force_error() {
    let mut c = controller_with(ControlConfig {
        admittance_integral_mm_per_ns: 10.0,
        ..ControlConfig::default()
    });
    let ki = c.config().admittance_integral_mm_per_ns;
    let xr = x_r(&c);
    // thumb-middle pinch along their common line: the measured forces are internal
    let d = (xr[2] - xr[0]).normalize();
    let normals = [Some(d), None, Some(-d)];
    let mut out = TickOutput::new(3);
    let mut first = None;
    for k in 0..250u64 {
        let inp = input(&c, k * 4_000_000, &xr, &normals);
        c.tick(&inp, &mut out);
        if k == 100 {
            first = Some(out);
        }
    }
    let (a, b) = (first.unwrap(), out);
    for i in [0, 2] {
        let (oa, ob) = (fo(&a, i), fo(&b, i));
        let err = (ob.f_cmd - ob.f_act).dot(&ob.normal);
        assert!(err.abs() > 0.5, "the synthetic force error is there: {err}");
        // x_g is unchanged between the two ticks (the operator holds still), so the
        // command moved by the integral alone: ki × error × 150 ticks × 4 ms along n
        let moved = (ob.x_cmd - oa.x_cmd).dot(&ob.normal) - (ob.x_g - oa.x_g).dot(&ob.normal);
        let expect = ki * err * 0.6;
        assert!(
            (moved - expect).abs() < 0.05 * expect.abs() + 1e-6,
            "finger {i}: moved {moved} mm, expected {expect}"
        );
    }
    // bounded
    for k in 250..5000u64 {
        let inp = input(&c, k * 4_000_000, &xr, &normals);
        c.tick(&inp, &mut out);
    }
    let max = c.config().admittance_max_mm;
    for i in [0, 2] {
        let o = fo(&out, i);
        let prop = (o.f_cmd - o.f_act) * c.config().admittance_mm_per_n;
        let prop = if prop.norm() > max {
            prop * (max / prop.norm())
        } else {
            prop
        };
        let integral = o.x_cmd - o.x_g - prop;
        assert!(integral.norm() <= max + 1e-9 && integral.norm() > 0.99 * max);
    }
}

/// The admittance's damping: each tick the displacement `x_cmd − x_g` moves toward
/// `K_p (f_cmd − f_act)` by `dt / (τ + dt)` of the way; with τ = 0 it is that at once.
#[test]
fn the_admittance_displacement_follows_the_force_error_with_its_time_constant() {
    for tau in [0.0, 0.03] {
        let mut c = controller_with(ControlConfig {
            admittance_tau_s: tau,
            ..ControlConfig::default()
        });
        let (kp, max) = (c.config().admittance_mm_per_n, c.config().admittance_max_mm);
        let xr = x_r(&c);
        let d = (xr[2] - xr[0]).normalize();
        let normals = [Some(d), None, Some(-d)];
        let mut out = TickOutput::new(3);
        let mut prev = [Vec3::zeros(); 3];
        let a = 0.004 / (tau + 0.004);
        let mut lag_seen = 0.0f64;
        for k in 0..100u64 {
            let inp = input(&c, k * 4_000_000, &xr, &normals);
            c.tick(&inp, &mut out);
            for i in [0, 2] {
                let o = fo(&out, i);
                let raw = forces::admittance_displacement(&o.f_cmd, &o.f_act, kp, max);
                let disp = o.x_cmd - o.x_g;
                // the first tick has no previous interval: dt is the nominal 4 ms too
                let expect = prev[i] + (raw - prev[i]) * a;
                assert!(
                    (disp - expect).norm() < 1e-9,
                    "tau {tau}, tick {k}, finger {i}: {disp} vs {expect}"
                );
                lag_seen = lag_seen.max((disp - raw).norm());
                prev[i] = disp;
            }
        }
        // the force error is there and ramps in (gaiting ramp), so a damped displacement
        // trails it; the paper's proportional one does not
        if tau == 0.0 {
            assert!(lag_seen < 1e-12, "undamped lag {lag_seen}");
        } else {
            assert!(lag_seen > 0.01, "damped lag {lag_seen} mm");
        }
    }
    assert!(
        ControlConfig {
            admittance_tau_s: -0.1,
            ..ControlConfig::default()
        }
        .validate()
        .is_err()
    );
}

#[test]
fn the_constraint_normal_turns_with_the_iop_not_with_the_measurement() {
    // A two-finger pinch turns by 20 deg about z while the measured normals stay where they
    // were (the robot lags): eq. (7) with the carried normal still puts x_g on the intended
    // surface; with the measured normal (normal_follow_s = 0, eq. 7 literally) the push
    // leaks into the tangential part.
    let turn = |cfg: ControlConfig| -> (TickOutput, TickOutput) {
        let mut c = controller_with(cfg);
        let xr = x_r(&c);
        let e = (xr[2] - xr[0]).normalize();
        let normals = [Some(e), None, Some(-e)];
        let push = 6.0;
        let x0 = [xr[0] + e * push, xr[1] - Vec3::z() * 30.0, xr[2] - e * push];
        let out0 = run(&mut c, 0, &x0, &normals);
        assert!(fo(&out0, 0).grasping && fo(&out0, 2).grasping);
        let mid = (xr[0] + xr[2]) / 2.0;
        let rot = *nalgebra::Rotation3::from_axis_angle(&Vec3::z_axis(), 0.35).matrix();
        let x1 = [0, 1, 2].map(|i| {
            if i == 1 {
                x0[1]
            } else {
                mid + rot * (x0[i] - mid)
            }
        });
        let out1 = run(&mut c, 4_000_000, &x1, &normals);
        (out0, out1)
    };
    let (_, carried) = turn(ControlConfig::default());
    let (_, literal) = turn(ControlConfig {
        normal_follow_s: 0.0,
        ..ControlConfig::default()
    });
    let yaw = |o: &TickOutput| {
        let d = fo(o, 2).x_g - fo(o, 0).x_g;
        d.y.atan2(d.x)
    };
    let yaw_o = {
        let d = fo(&carried, 2).x_o - fo(&carried, 0).x_o;
        d.y.atan2(d.x)
    };
    // carried: the pinch line of x_g turns with the operator's
    assert!(
        (yaw(&carried) - yaw_o).abs() < 0.02,
        "carried {} vs operator {}",
        yaw(&carried),
        yaw_o
    );
    assert!((fo(&carried, 0).n_g - fo(&carried, 0).normal).norm() > 0.3);
    // literal: x_g lags the operator's turn
    assert!(
        (yaw(&literal) - yaw_o).abs() > 0.05,
        "literal {} vs operator {}",
        yaw(&literal),
        yaw_o
    );
    assert!((fo(&literal, 0).n_g - fo(&literal, 0).normal).norm() < 1e-12);
}

#[test]
fn the_paper_preset_is_valid_and_has_none_of_dexlinks_additions() {
    let p = ControlConfig::paper();
    p.validate().unwrap();
    let d = ControlConfig::default();
    // the paper's figures
    assert_eq!(
        (
            p.release_threshold_mm,
            p.grasp_strength_n,
            p.admittance_mm_per_n
        ),
        (10.0, 3.0, 1.0)
    );
    assert_eq!(p.iop_translation, crate::control::IopTranslation::Index);
    // dexlink's additions, each off
    assert_eq!(p.normal_follow_s, 0.0, "eq. (7) with the measured normal");
    assert_eq!(p.admittance_tau_s, 0.0);
    assert_eq!(p.iop_index_settle_s, 0.0);
    assert_eq!(p.contact_grace_s, 0.0);
    assert_eq!(p.load_compensation_s, 0.0);
    assert!(!p.force_feedforward && !p.gravity_compensation);
    // and the defaults have each of them on
    assert!(d.normal_follow_s > 0.0 && d.admittance_tau_s > 0.0 && d.contact_grace_s > 0.0);
    assert!(d.load_compensation_s > 0.0 && d.force_feedforward && d.gravity_compensation);
    // what the paper does not give stays dexlink's
    assert_eq!(p.impedance, d.impedance);
    assert_eq!(
        (p.contact_on_n, p.contact_off_n),
        (d.contact_on_n, d.contact_off_n)
    );
}
