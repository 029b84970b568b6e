//! Shared scene for the simulator tests: the default hand around an object, a scripted
//! tripod or pinch grasp, driven through the real pipeline in lockstep.
#![allow(dead_code)]

use dexlink_common::{FingerId, FingerMap, HandModel, Vec3};
use dexlink_robot_station::control::{ControlConfig, Controller, TickOutput};
use dexlink_robot_station::driver::SimDriver;
use dexlink_robot_station::lockstep::{Lockstep, OperatorSample};
use dexlink_sim::{ObjectSpec, SimConfig};

#[derive(Debug)]
pub struct Scene {
    pub lock: Lockstep<SimDriver>,
    pub centre: Vec3,
    pub radius: f64,
    pub fingers: Vec<FingerId>,
}

/// Fingertip target for finger `f`: on the grip's surface line at its own y, pushed `push`
/// mm into the object, or `-gap` mm outside it.
pub fn target(scene: &Scene, f: FingerId, push: f64) -> Vec3 {
    let rc = 10.0;
    let c = scene.centre;
    let d = scene.radius + rc - push;
    match f.index() {
        0 => Vec3::new(c.x - d, c.y, c.z),
        1 => Vec3::new(c.x + d, c.y + 11.0, c.z),
        _ => Vec3::new(c.x + d, c.y - 11.0, c.z),
    }
}

pub fn scene(object: &str, fingers: &[FingerId], sim: SimConfig) -> Scene {
    let hand = HandModel::default_hand();
    let spec = ObjectSpec::load(object).unwrap();
    let centre = Vec3::from(spec.start_position_mm);
    let radius = 15.0;
    let mut driver = SimDriver::new(&hand, Some(&spec), sim).unwrap();
    let controller = Controller::new(hand.clone(), ControlConfig::default()).unwrap();
    let mut sc = Scene {
        lock: Lockstep::new(controller, driver_dummy()),
        centre,
        radius,
        fingers: fingers.to_vec(),
    };
    // start every finger 12 mm off its grasp point
    let mut q0 = FingerMap::splat(3, [0.0; 3]);
    for f in FingerId::all(3) {
        let m = hand.finger(f);
        let t = target(&sc, f, -12.0);
        let r =
            dexlink_robot_station::control::ik::solve(m, &t, &m.mid_range(), &Default::default());
        q0[f] = r.q;
    }
    driver.sim.set_joint_positions(&q0);
    sc.lock = Lockstep::new(
        Controller::new(hand, ControlConfig::default()).unwrap(),
        driver,
    );
    sc
}

fn driver_dummy() -> SimDriver {
    let hand = HandModel::default_hand();
    SimDriver::new(&hand, None, SimConfig::default()).unwrap()
}

/// Operator command at time t: approach over 0.5 s, then hold `push` mm in.
pub fn operator(sc: &Scene, t: f64, push: f64) -> FingerMap<OperatorSample> {
    let mut ops = FingerMap::splat(
        3,
        OperatorSample {
            x_o: Vec3::zeros(),
            valid: true,
            q_o: None,
        },
    );
    let a = (t / 0.5).min(1.0);
    for f in FingerId::all(3) {
        let active = sc.fingers.contains(&f);
        let p = if active {
            -12.0 + a * (12.0 + push)
        } else {
            -12.0
        };
        ops[f].x_o = target(sc, f, p);
    }
    ops
}

pub fn run_until(
    sc: &mut Scene,
    t_end: f64,
    push: f64,
    mut each: impl FnMut(f64, &TickOutput, &Scene),
) {
    loop {
        let t = sc.lock.driver.sim.time_s();
        if t >= t_end - 1e-9 {
            break;
        }
        let ops = operator(sc, t, push);
        let out = *sc.lock.step(&ops).unwrap();
        each(t, &out, sc);
    }
}
