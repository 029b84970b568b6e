//! The rapier world of the hand and an object, stepped in fixed control periods.

use crate::object::{ObjectSpec, Shape};
use crate::rng::Rng;
use ::nalgebra::{Quaternion, UnitQuaternion};
use dexlink_common::{FingerId, FingerMap, FingerModel, HandModel, Mat3, Vec3};
use rapier3d::dynamics::{MultibodyDofCoupling, MultibodyJointHandle};
use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::parry::mass_properties::MassProperties;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

/// Fingertip force/torque sensor model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Standard deviation of the white force noise per axis, N.
    pub force_noise_n: f64,
    /// Standard deviation of the white moment noise per axis, N·mm.
    pub torque_noise_nmm: f64,
    /// Largest constant force bias per axis (drawn from the seed), N.
    pub force_bias_n: f64,
    /// Largest constant moment bias per axis, N·mm.
    pub torque_bias_nmm: f64,
    /// First-order low-pass cut-off applied at the physics rate, Hz (0: none).
    pub filter_hz: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            force_noise_n: 0.01,
            torque_noise_nmm: 0.1,
            force_bias_n: 0.01,
            torque_bias_nmm: 0.1,
            filter_hz: 150.0,
        }
    }
}

impl SensorConfig {
    /// A perfect sensor (tests that check the physics, not the sensor).
    pub fn ideal() -> SensorConfig {
        SensorConfig {
            force_noise_n: 0.0,
            torque_noise_nmm: 0.0,
            force_bias_n: 0.0,
            torque_bias_nmm: 0.0,
            filter_hz: 0.0,
        }
    }
}

/// Simulator settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Control period: one [`SimHand::step`] advances this much, s.
    pub control_dt_s: f64,
    /// Physics steps per control period.
    pub substeps: u32,
    /// rapier solver iterations per physics step.
    pub solver_iterations: usize,
    /// Gravity in the palm frame, m/s² (palm down: −z).
    pub gravity_mps2: [f64; 3],
    /// Seed of the sensor bias and noise.
    pub seed: u64,
    /// Torsional friction: μ_spin = friction × this contact patch radius, mm.
    pub torsion_patch_mm: f64,
    /// Torsional stick: the stiffness of the spring that holds a sticking contact's spin,
    /// as a fraction of the explicit-integration stability bound `1 / (I⁻¹ dt²)` of the pair
    /// (I⁻¹: the object's inverse inertia about the normal, doubled). The spring and its
    /// damper are bounded by the Coulomb torque μ_spin·F_n; past it the contact spins
    /// (slips) and the spring re-anchors (an elasto-plastic friction model).
    pub torsion_stick: f64,
    /// Contact compliance (rapier's soft contacts): natural frequency, Hz, and damping ratio.
    /// It stands for the fingertip's compliant skin.
    pub contact_hz: f64,
    pub contact_damping_ratio: f64,
    pub sensor: SensorConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            control_dt_s: 0.004,
            substeps: 2,
            solver_iterations: 4,
            gravity_mps2: [0.0, 0.0, -9.81],
            seed: 1,
            torsion_patch_mm: 3.0,
            torsion_stick: 0.05,
            contact_hz: 120.0,
            contact_damping_ratio: 10.0,
            sensor: SensorConfig::default(),
        }
    }
}

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("simulator config: {0}")]
    Config(String),
    #[error("rapier refused a joint of finger {0}")]
    Joint(FingerId),
    #[error("command for finger {0} is not finite")]
    NonFinite(FingerId),
    #[error("the simulation diverged (non-finite state) at t = {0} s")]
    Diverged(f64),
}

/// What the robot writes to one finger each control period: joint impedance targets and
/// feed-forward torques, for the three actuated joints (abduction, MCP, PIP).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FingerCommand {
    /// rad
    pub q_target: [f64; 3],
    /// N·m/rad
    pub stiffness: [f64; 3],
    /// N·m·s/rad
    pub damping: [f64; 3],
    /// N·m
    pub tau_ff: [f64; 3],
}

impl FingerCommand {
    pub fn hold(q: [f64; 3]) -> FingerCommand {
        FingerCommand {
            q_target: q,
            stiffness: [2.0, 2.5, 1.0],
            damping: [0.02, 0.025, 0.012],
            tau_ff: [0.0; 3],
        }
    }
}

/// Ground truth of a fingertip contact, for tests and evaluation only (the controller never
/// sees it).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct TrueContact {
    pub in_contact: bool,
    /// Contact point, palm frame, mm.
    pub point_mm: Vec3,
    /// Normal from the fingertip toward the object, palm frame.
    pub normal: Vec3,
    /// Total force of the object on the fingertip, palm frame, N.
    pub force_n: Vec3,
}

/// A body the object touches that has no force sensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ContactBody {
    Palm,
    /// The environment's supports of the object description (`[[support]]`).
    Support,
    /// A finger link: 0 the abduction knuckle, 1 proximal, 2 middle, 3 distal (its
    /// colliders other than the fingertip sphere).
    Link {
        finger: FingerId,
        link: u8,
    },
}

/// A contact of the object with a body that has no force sensor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UnsensedContact {
    pub body: ContactBody,
    /// Force of that body on the object, palm frame, N.
    pub force_n: Vec3,
}

/// One finger's sensors.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct FingerReading {
    /// Joint encoders (abduction, MCP, PIP), rad, and their rates, rad/s.
    pub q: [f64; 3],
    pub qd: [f64; 3],
    /// Fingertip F/T sensor: force on the fingertip (N) and moment about the sensor origin
    /// (N·mm), in the sensor (distal link) frame.
    pub force_n: Vec3,
    pub torque_nmm: Vec3,
    pub truth: TrueContact,
}

/// Everything the simulator reports after a step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimReading {
    /// Simulated time, ns.
    pub time_ns: u64,
    pub fingers: FingerMap<FingerReading>,
    /// Motion capture of the object: position (mm) and orientation, palm frame.
    pub object_position_mm: Vec3,
    pub object_rotation: Mat3,
}

#[derive(Debug)]
struct SimFinger {
    model: FingerModel,
    links: [RigidBodyHandle; 4],
    joints: [MultibodyJointHandle; 4],
    tip: ColliderHandle,
    bias_f: Vec3,
    bias_m: Vec3,
    filt_f: Vec3,
    filt_m: Vec3,
    /// Normal force and normal at the tip in the last physics step (for torsion).
    last_fn: f64,
    last_n: Vector,
    /// Torsional friction torque applied to the fingertip in the current step.
    torsion: Vector,
    /// Relative spin of fingertip and object about the normal since the contact last
    /// stuck, rad (the stick spring's stretch).
    spin: f64,
}

/// The simulated hand and its object.
pub struct SimHand {
    world: PhysicsWorld,
    cfg: SimConfig,
    fingers: Vec<SimFinger>,
    object: Option<RigidBodyHandle>,
    object_colliders: Vec<ColliderHandle>,
    /// The fixed body that carries the object description's supports.
    supports: Option<RigidBodyHandle>,
    object_friction: f64,
    step_count: u64,
    rng: Rng,
    reading: SimReading,
}

impl std::fmt::Debug for SimHand {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimHand")
            .field("fingers", &self.fingers.len())
            .field("time_ns", &self.reading.time_ns)
            .finish()
    }
}

const MM: f64 = 1e-3;
const FINGERS: Group = Group::GROUP_1;
const OBJECT: Group = Group::GROUP_2;
const PALM: Group = Group::GROUP_3;

fn vec_m(p_mm: &Vec3) -> Vector {
    Vector::new(p_mm.x * MM, p_mm.y * MM, p_mm.z * MM)
}
fn to_na(v: Vector) -> Vec3 {
    Vec3::new(v.x, v.y, v.z)
}
fn rot_of(m: &Mat3) -> Rotation {
    // Direct conversion (from_matrix iterates from the identity and can miss half-turns).
    let q = UnitQuaternion::from_rotation_matrix(&::nalgebra::Rotation3::from_matrix_unchecked(*m));
    Rotation::from_xyzw(q.i, q.j, q.k, q.w)
}
fn mat_of(q: &Rotation) -> Mat3 {
    *UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z))
        .to_rotation_matrix()
        .matrix()
}

/// The collider of one part, placed in its parent's frame (the object's, or the palm's for
/// a support).
fn part_collider(part: &crate::object::Part) -> ColliderBuilder {
    let r = part.radius_mm * MM;
    // rapier's cylinders and capsules run along y; dexlink's along the part's z.
    let z_to_y = Rotation::from_rotation_x(std::f64::consts::FRAC_PI_2);
    let builder = match part.shape {
        Shape::Cylinder => ColliderBuilder::cylinder(0.5 * part.length_mm * MM, r),
        Shape::Capsule => ColliderBuilder::capsule_y(0.5 * part.length_mm * MM, r),
        Shape::Sphere => ColliderBuilder::ball(r),
        Shape::Box => ColliderBuilder::cuboid(
            0.5 * part.size_mm[0] * MM,
            0.5 * part.size_mm[1] * MM,
            0.5 * part.size_mm[2] * MM,
        ),
    };
    let local_rot = rot_of(&part.rotation());
    let rot = match part.shape {
        Shape::Cylinder | Shape::Capsule => local_rot * z_to_y,
        _ => local_rot,
    };
    builder.position(Pose::from_parts(vec_m(&Vec3::from(part.position_mm)), rot))
}

fn groups(member: Group, filter: Group) -> InteractionGroups {
    InteractionGroups::new(member, filter, InteractionTestMode::And)
}
/// The friction tangent rapier's solver uses for a contact direction (Pixar's branchless
/// orthonormal basis, as in rapier's `OrthonormalBasis`).
fn solver_tangent(d: Vector) -> Vector {
    let sign = 1f64.copysign(d.z);
    let a = -1.0 / (sign + d.z);
    let b = d.x * d.y * a;
    Vector::new(b, sign + d.y * d.y * a, -d.y)
}

impl SimHand {
    /// Build the world: the palm, one multibody per finger, and the object (held in place
    /// by a fixture until [`SimHand::release_object`]).
    pub fn new(
        hand: &HandModel,
        object: Option<&ObjectSpec>,
        cfg: SimConfig,
    ) -> Result<SimHand, SimError> {
        if !(cfg.control_dt_s > 0.0 && cfg.control_dt_s < 0.1)
            || cfg.substeps == 0
            || cfg.solver_iterations == 0
        {
            return Err(SimError::Config(
                "need 0 < control_dt_s < 0.1, substeps >= 1, solver_iterations >= 1".into(),
            ));
        }
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(
            cfg.gravity_mps2[0],
            cfg.gravity_mps2[1],
            cfg.gravity_mps2[2],
        );
        {
            let ip = &mut world.integration_parameters;
            ip.dt = cfg.control_dt_s / cfg.substeps as f64;
            ip.num_solver_iterations = cfg.solver_iterations;
            ip.friction_model = FrictionModel::Coulomb;
            // Objects are centimetre-sized: tolerances scale with this length unit.
            ip.length_unit = 0.01;
            // Accuracy over speed: no quasi-static contact recycling (it freezes contact anchors
            // and normals between full updates) and no manifold clustering (the sensor reads
            // the fingertip's own manifolds).
            ip.contact_recycling = false;
            ip.contact_clustering = false;
            ip.contact_softness =
                SpringCoefficients::new(cfg.contact_hz, cfg.contact_damping_ratio);
            ip.static_contact_softness =
                SpringCoefficients::new(2.0 * cfg.contact_hz, cfg.contact_damping_ratio);
        }
        // Palm: a fixed slab above the fingers (z in [0, 20] mm).
        let palm = world.insert_body(RigidBodyBuilder::fixed());
        world.insert_collider(
            ColliderBuilder::cuboid(0.07, 0.04, 0.01)
                .translation(Vector::new(-0.01, 0.0, 0.01))
                .collision_groups(groups(PALM, OBJECT)),
            Some(palm),
        );
        let mut rng = Rng::new(cfg.seed);
        let mut fingers = Vec::new();
        for model in hand.fingers() {
            fingers.push(build_finger(&mut world, model, &cfg, &mut rng)?);
        }
        let mut sim = SimHand {
            world,
            reading: SimReading {
                time_ns: 0,
                fingers: FingerMap::splat(hand.n_fingers(), FingerReading::default()),
                object_position_mm: Vec3::zeros(),
                object_rotation: Mat3::identity(),
            },
            cfg,
            fingers,
            object: None,
            object_colliders: Vec::new(),
            supports: None,
            object_friction: 0.0,
            step_count: 0,
            rng,
        };
        if let Some(spec) = object {
            sim.add_object(spec);
        }
        // Place the chains at their (clamped) zero pose; this also makes each multibody read
        // its root pose from the root body.
        let q0 = FingerMap::splat(hand.n_fingers(), [0.0; 3]);
        sim.set_joint_positions(&q0);
        Ok(sim)
    }

    fn add_object(&mut self, spec: &ObjectSpec) {
        let pose = Pose::from_parts(
            vec_m(&Vec3::from(spec.start_position_mm)),
            rot_of(&spec.start_rotation()),
        );
        let body = self.world.insert_body(
            RigidBodyBuilder::kinematic_position_based()
                .pose(pose)
                .can_sleep(false)
                .ccd_enabled(false),
        );
        let density = spec.mass_kg / (spec.total_volume() * 1e-9);
        for part in &spec.parts {
            let h = self.world.insert_collider(
                part_collider(part)
                    .density(density)
                    .friction(spec.friction)
                    .friction_combine_rule(CoefficientCombineRule::Min)
                    .collision_groups(groups(OBJECT, FINGERS | PALM)),
                Some(body),
            );
            self.object_colliders.push(h);
        }
        // the environment's supports: fixed, in the palm frame, in the palm's group (they
        // touch the object only), with the object's friction
        if !spec.supports.is_empty() {
            let fixed = self.world.insert_body(RigidBodyBuilder::fixed());
            self.supports = Some(fixed);
            for part in &spec.supports {
                self.world.insert_collider(
                    part_collider(part)
                        .friction(spec.friction)
                        .friction_combine_rule(CoefficientCombineRule::Min)
                        .collision_groups(groups(PALM, OBJECT)),
                    Some(fixed),
                );
            }
        }
        self.object = Some(body);
        self.object_friction = spec.friction;
    }

    /// Let go of the object: from now on gravity and the fingers alone hold it.
    pub fn release_object(&mut self) {
        if let Some(h) = self.object {
            self.world.bodies[h].set_body_type(RigidBodyType::Dynamic, true);
        }
    }

    /// Pin the object where it is (the fixture grabs it again).
    pub fn fix_object(&mut self) {
        if let Some(h) = self.object {
            let b = &mut self.world.bodies[h];
            b.set_body_type(RigidBodyType::KinematicPositionBased, true);
            b.set_linvel(Vector::ZERO, true);
            b.set_angvel(Vector::ZERO, true);
        }
    }

    /// Place the fingers at joint angles `q` at rest (initial conditions).
    pub fn set_joint_positions(&mut self, q: &FingerMap<[f64; 3]>) {
        for (i, f) in self.fingers.iter().enumerate() {
            let qi = f.model.clamp(q.as_slice()[i]);
            let vals = [qi[0], qi[1], qi[2], f.model.dip_ratio * qi[2]];
            for (k, jh) in f.joints.iter().enumerate() {
                if let Some((mb, link)) = self.world.multibody_joints.get_mut(*jh) {
                    let l = mb.link_mut(link).expect("link of its own joint");
                    let cur = l.joint.coords()[3];
                    l.joint.apply_displacement(&[vals[k] - cur]);
                }
            }
            if let Some((mb, _)) = self.world.multibody_joints.get_mut(f.joints[0]) {
                mb.generalized_velocity_mut().fill(0.0);
                mb.forward_kinematics(&self.world.bodies, true);
                mb.update_rigid_bodies(&mut self.world.bodies, true);
            }
        }
        let zero = FingerMap::splat(self.fingers.len(), (Vec3::zeros(), Vec3::zeros()));
        self.read_state(&zero, &[TrueContact::default(); 5]);
    }

    /// The latest reading.
    pub fn reading(&self) -> &SimReading {
        &self.reading
    }

    pub fn time_s(&self) -> f64 {
        self.reading.time_ns as f64 * 1e-9
    }

    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// Advance one control period with these joint commands.
    pub fn step(&mut self, cmds: &FingerMap<FingerCommand>) -> Result<&SimReading, SimError> {
        for (f, c) in cmds.iter() {
            let all = c
                .q_target
                .iter()
                .chain(&c.stiffness)
                .chain(&c.damping)
                .chain(&c.tau_ff);
            if !all.clone().all(|v| v.is_finite()) {
                return Err(SimError::NonFinite(f));
            }
        }
        // Motors: joint impedance on the three actuated joints, saturated at the torque limit.
        for (i, f) in self.fingers.iter().enumerate() {
            let c = &cmds.as_slice()[i];
            for k in 0..3 {
                if let Some((mb, link)) = self.world.multibody_joints.get_mut(f.joints[k]) {
                    let data = &mut mb.link_mut(link).expect("link").joint.data;
                    data.set_motor_position(
                        JointAxis::AngX,
                        c.q_target[k],
                        c.stiffness[k].max(0.0),
                        c.damping[k].max(0.0),
                    );
                    data.set_motor_max_force(JointAxis::AngX, f.model.torque_limits[k]);
                }
            }
        }
        let dt = self.world.integration_parameters.dt;
        let n = self.fingers.len();
        let mut acc = FingerMap::splat(n, (Vec3::zeros(), Vec3::zeros()));
        let mut truth = [TrueContact::default(); 5];
        for _ in 0..self.cfg.substeps {
            self.apply_torques(cmds);
            self.world.step();
            self.step_count += 1;
            for i in 0..n {
                let (f_tip, m_tip, t) = self.tip_wrench(i, dt);
                let (af, am) = &mut acc.as_mut_slice()[i];
                *af += f_tip;
                *am += m_tip;
                truth[i] = t;
            }
        }
        let inv = 1.0 / self.cfg.substeps as f64;
        for (af, am) in acc.as_mut_slice() {
            *af *= inv;
            *am *= inv;
        }
        self.reading.time_ns += (self.cfg.control_dt_s * 1e9).round() as u64;
        self.read_state(&acc, &truth);
        let ok = self
            .reading
            .fingers
            .as_slice()
            .iter()
            .all(|f| f.q.iter().chain(&f.qd).all(|v| v.is_finite()))
            && self
                .reading
                .object_position_mm
                .iter()
                .all(|v| v.is_finite());
        if !ok {
            return Err(SimError::Diverged(self.time_s()));
        }
        Ok(&self.reading)
    }

    /// Feed-forward joint torques (equal and opposite on the two links of each joint), and
    /// the regularized torsional friction at each fingertip contact (equal and opposite on
    /// fingertip and object). rapier keeps applied torques between steps: reset them first.
    fn apply_torques(&mut self, cmds: &FingerMap<FingerCommand>) {
        self.apply_torques_inner(cmds);
    }

    /// Torsional friction at fingertip `i` for the coming step: `(normal, torque, spin)`,
    /// the torque on the fingertip (the object gets the opposite) and the stick spring's new
    /// stretch. A sticking contact is a stiff spring-damper on the relative spin about the
    /// normal (it holds a steady moment, such as gravity's about a pinch line, with a
    /// milliradian of spin); the torque is bounded by the Coulomb torque μ_spin·F_n, past
    /// which the contact slips and the spring re-anchors.
    fn torsion(&self, i: usize) -> Option<(Vector, f64, f64)> {
        let f = &self.fingers[i];
        let o = self.object?;
        if f.last_fn <= 0.0 {
            return None;
        }
        let n = f.last_n;
        let tip = &self.world.bodies[f.links[3]];
        let obj = &self.world.bodies[o];
        let w_rel = (tip.angvel() - obj.angvel()).dot(n);
        let coulomb = self.object_friction * self.cfg.torsion_patch_mm * MM * f.last_fn;
        // Inverse inertia of the pair about the normal. The fingertip ends a chain of
        // joints anchored to the palm and held by stiff joint springs; its free-body inertia
        // (a few grams) would bound the spring at almost nothing. The object's (doubled, for
        // the share of a fingertip that can spin through its joints) is the bound; against
        // a fixed object, the fingertip's.
        let inv_i = if obj.is_dynamic() {
            2.0 * n.dot(obj.mass_properties().effective_world_inv_inertia.mul_vec(n))
        } else {
            n.dot(tip.mass_properties().effective_world_inv_inertia.mul_vec(n))
        };
        if !(inv_i > 0.0) {
            return Some((n, 0.0, 0.0));
        }
        let dt = self.world.integration_parameters.dt;
        let k = self.cfg.torsion_stick / (inv_i * dt * dt);
        let c = 0.5 / (inv_i * dt);
        let mut spin = f.spin + w_rel * dt;
        let tau = -(k * spin + c * w_rel);
        if tau.abs() > coulomb {
            // slipping: the spring re-anchors at the Coulomb bound
            spin = -tau.signum() * (coulomb - c * w_rel.abs()).max(0.0) / k;
            return Some((n, tau.signum() * coulomb, spin));
        }
        Some((n, tau, spin))
    }

    fn apply_torques_inner(&mut self, cmds: &FingerMap<FingerCommand>) {
        for f in &self.fingers {
            for h in f.links {
                self.world.bodies[h].reset_torques(false);
            }
        }
        if let Some(o) = self.object {
            self.world.bodies[o].reset_torques(false);
        }
        let mut applied = [Vector::ZERO; 5];
        let mut spins = [0.0; 5];
        for (i, f) in self.fingers.iter().enumerate() {
            let c = &cmds.as_slice()[i];
            // joint k turns link k relative to its parent (link k-1, or the fixed root)
            for k in 0..3 {
                if c.tau_ff[k] == 0.0 {
                    continue;
                }
                let child = f.links[k];
                let axis = joint_axis_world(&self.world.bodies[child], k);
                self.world.bodies[child].add_torque(axis * c.tau_ff[k], true);
                if k > 0 {
                    self.world.bodies[f.links[k - 1]].add_torque(-axis * c.tau_ff[k], true);
                }
            }
            let torsion = self.torsion(i);
            if let (Some(o), Some((n, tau, _))) = (self.object, torsion) {
                self.world.bodies[f.links[3]].add_torque(n * tau, true);
                if self.world.bodies[o].is_dynamic() {
                    self.world.bodies[o].add_torque(-n * tau, true);
                }
            }
            applied[i] = torsion.map(|(n, tau, _)| n * tau).unwrap_or(Vector::ZERO);
            spins[i] = torsion.map(|(_, _, s)| s).unwrap_or(0.0);
        }
        for ((f, a), s) in self.fingers.iter_mut().zip(applied).zip(spins) {
            f.torsion = a;
            f.spin = s;
        }
    }

    /// The wrench of the object on fingertip `i` in the last physics step, rebuilt from the
    /// contact manifolds: normal and friction impulses divided by the step, applied at the
    /// sphere's contact point, moments about the sphere centre; plus the torsional friction.
    /// Palm frame, N and N·mm.
    fn tip_wrench(&mut self, i: usize, dt: f64) -> (Vec3, Vec3, TrueContact) {
        let (tip, _tip_body, radius) = {
            let f = &self.fingers[i];
            (f.tip, f.links[3], f.model.contact_radius() * MM)
        };
        let centre = self.world.colliders[tip].position().translation;
        let mut force = Vector::ZERO;
        let mut moment = Vector::ZERO;
        let mut fn_sum = 0.0;
        let mut n_acc = Vector::ZERO;
        for pair in self.world.narrow_phase.contact_pairs_with(tip) {
            let tip_is_1 = pair.collider1 == tip;
            for m in pair.solver_manifolds() {
                // normal: from collider 1 to collider 2; force direction on body 1 is −normal
                let dir1 = -m.data.normal;
                let t1 = solver_tangent(dir1);
                let t2 = dir1.cross(t1);
                let toward_object = if tip_is_1 {
                    m.data.normal
                } else {
                    -m.data.normal
                };
                for p in &m.points {
                    let imp = p.data.impulse;
                    let ti = p.data.tangent_impulse;
                    let on1 = (dir1 * imp + t1 * ti.x + t2 * ti.y) / dt;
                    let on_tip = if tip_is_1 { on1 } else { -on1 };
                    force += on_tip;
                    moment += (toward_object * radius).cross(on_tip);
                    fn_sum += imp / dt;
                    n_acc += toward_object * (imp / dt);
                }
            }
        }
        let n = if n_acc.length() > 1e-12 {
            n_acc.normalize()
        } else {
            Vector::ZERO
        };
        // the torsional friction applied in this step is part of the fingertip's wrench
        let f = &mut self.fingers[i];
        moment += f.torsion;
        f.last_fn = fn_sum;
        f.last_n = n;
        let truth = TrueContact {
            in_contact: fn_sum > 0.0,
            point_mm: to_na(centre + n * radius) / MM,
            normal: to_na(n),
            force_n: to_na(force),
        };
        (to_na(force), to_na(moment) / MM, truth)
    }

    /// Encoders, sensor model (frame change, bias, noise, filter) and motion capture.
    fn read_state(&mut self, tip_wrench: &FingerMap<(Vec3, Vec3)>, truth: &[TrueContact; 5]) {
        let dt_phys = self.cfg.control_dt_s;
        let alpha = if self.cfg.sensor.filter_hz > 0.0 {
            let rc = 1.0 / (2.0 * std::f64::consts::PI * self.cfg.sensor.filter_hz);
            dt_phys / (rc + dt_phys)
        } else {
            1.0
        };
        let s = self.cfg.sensor;
        for (i, f) in self.fingers.iter_mut().enumerate() {
            let mut q = [0.0; 3];
            let mut qd = [0.0; 3];
            for k in 0..3 {
                if let Some((mb, link)) = self.world.multibody_joints.get(f.joints[k]) {
                    let l = mb.link(link).expect("link");
                    q[k] = l.joint.coords()[3];
                    qd[k] = mb.joint_velocity(l)[0];
                }
            }
            let rs = mat_of(self.world.bodies[f.links[3]].rotation());
            let (fw, mw) = tip_wrench.as_slice()[i];
            let mut fs = rs.transpose() * fw + f.bias_f;
            let mut ms = rs.transpose() * mw + f.bias_m;
            if s.force_noise_n > 0.0 || s.torque_noise_nmm > 0.0 {
                let rng = &mut self.rng;
                fs += Vec3::new(rng.normal(), rng.normal(), rng.normal()) * s.force_noise_n;
                ms += Vec3::new(rng.normal(), rng.normal(), rng.normal()) * s.torque_noise_nmm;
            }
            f.filt_f += (fs - f.filt_f) * alpha;
            f.filt_m += (ms - f.filt_m) * alpha;
            self.reading.fingers.as_mut_slice()[i] = FingerReading {
                q,
                qd,
                force_n: f.filt_f,
                torque_nmm: f.filt_m,
                truth: truth[i],
            };
        }
        if let Some(o) = self.object {
            let b = &self.world.bodies[o];
            self.reading.object_position_mm = to_na(b.translation()) / MM;
            self.reading.object_rotation = mat_of(b.rotation());
        }
    }

    /// True pose of the distal link's fingertip sphere centre, mm (tests).
    pub fn true_tip_mm(&self, f: FingerId) -> Vec3 {
        to_na(
            self.world.colliders[self.fingers[f.index()].tip]
                .position()
                .translation,
        ) / MM
    }

    /// Contacts of the object with bodies that have no force sensor (the palm, and the
    /// finger links other than the fingertip sphere) in the last physics step: the body and
    /// the total force the object receives from it, palm frame, N. A grasp that leans on
    /// those is not the grasp the controller sees; experiments report it.
    pub fn unsensed_contacts(&self) -> Vec<UnsensedContact> {
        let dt = self.world.integration_parameters.dt;
        let tips: Vec<ColliderHandle> = self.fingers.iter().map(|f| f.tip).collect();
        let mut out: Vec<UnsensedContact> = Vec::new();
        for &oc in &self.object_colliders {
            for pair in self.world.narrow_phase.contact_pairs_with(oc) {
                let other = if pair.collider1 == oc {
                    pair.collider2
                } else {
                    pair.collider1
                };
                if tips.contains(&other) || self.object_colliders.contains(&other) {
                    continue;
                }
                let obj_is_1 = pair.collider1 == oc;
                let mut force = Vector::ZERO;
                for m in pair.solver_manifolds() {
                    let dir1 = -m.data.normal;
                    let t1 = solver_tangent(dir1);
                    let t2 = dir1.cross(t1);
                    for p in &m.points {
                        let on1 = (dir1 * p.data.impulse
                            + t1 * p.data.tangent_impulse.x
                            + t2 * p.data.tangent_impulse.y)
                            / dt;
                        force += if obj_is_1 { on1 } else { -on1 };
                    }
                }
                if force.length() == 0.0 {
                    continue;
                }
                let parent = self.world.colliders[other].parent();
                let body = self
                    .fingers
                    .iter()
                    .enumerate()
                    .find_map(|(i, f)| {
                        let k = f.links.iter().position(|l| Some(*l) == parent)?;
                        Some(ContactBody::Link {
                            finger: FingerId::new(i)?,
                            link: k as u8,
                        })
                    })
                    .unwrap_or(if parent.is_some() && parent == self.supports {
                        ContactBody::Support
                    } else {
                        ContactBody::Palm
                    });
                match out.iter_mut().find(|c| c.body == body) {
                    Some(c) => c.force_n += to_na(force),
                    None => out.push(UnsensedContact {
                        body,
                        force_n: to_na(force),
                    }),
                }
            }
        }
        out
    }

    /// Object mass as the physics engine sees it, kg.
    pub fn object_mass_kg(&self) -> Option<f64> {
        self.object.map(|o| self.world.bodies[o].mass())
    }

    /// Object linear velocity, mm/s.
    pub fn object_velocity_mm_s(&self) -> Option<Vec3> {
        self.object
            .map(|o| to_na(self.world.bodies[o].linvel()) / MM)
    }

    /// A hash of the full physical state, for determinism checks.
    pub fn state_digest(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut mix = |v: f64| {
            h ^= v.to_bits();
            h = h.wrapping_mul(0x1000_0000_01b3);
        };
        for (_, b) in self.world.bodies.iter() {
            let t = b.translation();
            let r = b.rotation();
            for v in [
                t.x,
                t.y,
                t.z,
                r.x,
                r.y,
                r.z,
                r.w,
                b.linvel().x,
                b.linvel().y,
                b.linvel().z,
            ] {
                mix(v);
            }
        }
        for f in self.reading.fingers.as_slice() {
            for v in f.force_n.iter().chain(f.torque_nmm.iter()) {
                mix(*v);
            }
        }
        h
    }
}

/// World axis of joint `k` of a finger, read off its child link (abduction: link z; the
/// flexion joints: link y).
fn joint_axis_world(child: &RigidBody, k: usize) -> Vector {
    let local = if k == 0 { Vector::Z } else { Vector::Y };
    *child.rotation() * local
}

#[allow(clippy::too_many_lines)] // one finger's bodies and joints in the model's order; to split
fn build_finger(
    world: &mut PhysicsWorld,
    model: &FingerModel,
    cfg: &SimConfig,
    rng: &mut Rng,
) -> Result<SimFinger, SimError> {
    let frames = model.frames(&[0.0; 3]);
    let rb = rot_of(&model.base_rotation);
    let base = Pose::from_parts(vec_m(&model.base_position), rb);
    let root = world.insert_body(RigidBodyBuilder::fixed().pose(base));
    let at = |p: &Vec3| Pose::from_parts(vec_m(p), rb);
    let dyn_body = |pose: Pose| RigidBodyBuilder::dynamic().pose(pose).can_sleep(false);
    // link 0: the abduction carrier (no collider; a little mass so the chain is well posed)
    let l0 = world.insert_body(
        dyn_body(at(&frames.joints[0]))
            .additional_mass_properties(MassProperties::from_ball(model.link_density, 0.004)),
    );
    let l1 = world.insert_body(dyn_body(at(&frames.joints[0])));
    let l2 = world.insert_body(dyn_body(at(&frames.joints[1])));
    let l3 = world.insert_body(dyn_body(at(&frames.joints[2])));
    // every finger collider: the hand's link density, fingertip friction 1.0 (the object's
    // own friction wins through the min rule), touching the object only
    let skin = |b: ColliderBuilder| {
        b.density(model.link_density)
            .friction(1.0)
            .friction_combine_rule(CoefficientCombineRule::Min)
            .collision_groups(groups(FINGERS, OBJECT))
    };
    let capsule = |len: f64, radius: f64| {
        ColliderBuilder::capsule_from_endpoints(Vector::ZERO, Vector::new(len, 0.0, 0.0), radius)
    };
    // the links' solids as the hand model defines them (its mass model uses the same)
    let [s1, s2, s3] = model.link_solids();
    for (s, body) in [(s1, l1), (s2, l2), (s3, l3)] {
        world.insert_collider(
            skin(capsule(s.capsule_length * MM, s.capsule_radius * MM)),
            Some(body),
        );
    }
    let (at, rb) = s3.ball.ok_or(SimError::Joint(model.id))?;
    let tip = world.insert_collider(
        skin(ColliderBuilder::ball(rb * MM).translation(Vector::new(at * MM, 0.0, 0.0))),
        Some(l3),
    );
    let lim = model.limits;
    let dip_lim = [model.dip_ratio * lim[2][0], model.dip_ratio * lim[2][1]];
    let hold = FingerCommand::hold([0.0; 3]);
    let motor = |axis: Vector, anchor: Vector, limits: [f64; 2], k: usize| {
        RevoluteJointBuilder::new(axis)
            .local_anchor1(anchor)
            .local_anchor2(Vector::ZERO)
            .limits(limits)
            .motor_model(MotorModel::ForceBased)
            .motor_position(0.0, hold.stiffness[k], hold.damping[k])
            .motor_max_force(model.torque_limits[k])
            .contacts_enabled(false)
    };
    let id = model.id;
    let j0 = world
        .insert_multibody_joint(root, l0, motor(Vector::Z, Vector::ZERO, lim[0], 0))
        .ok_or(SimError::Joint(id))?;
    let j1 = world
        .insert_multibody_joint(l0, l1, motor(Vector::Y, Vector::ZERO, lim[1], 1))
        .ok_or(SimError::Joint(id))?;
    let j2 = world
        .insert_multibody_joint(
            l1,
            l2,
            motor(
                Vector::Y,
                Vector::new(model.links[0] * MM, 0.0, 0.0),
                lim[2],
                2,
            ),
        )
        .ok_or(SimError::Joint(id))?;
    // DIP: no motor (a motor with zero gains would lock it); coupled to the PIP instead.
    let j3 = world
        .insert_multibody_joint(
            l2,
            l3,
            RevoluteJointBuilder::new(Vector::Y)
                .local_anchor1(Vector::new(model.links[1] * MM, 0.0, 0.0))
                .local_anchor2(Vector::ZERO)
                .limits(dip_lim)
                .contacts_enabled(false),
        )
        .ok_or(SimError::Joint(id))?;
    let pip_link = world
        .multibody_joints
        .get(j2)
        .map(|(_, l)| l)
        .ok_or(SimError::Joint(id))?;
    let (mb, dip_link) = world
        .multibody_joints
        .get_mut(j3)
        .ok_or(SimError::Joint(id))?;
    mb.add_dof_coupling(MultibodyDofCoupling {
        link1: pip_link,
        dof1: 0,
        axis1: 3,
        link2: dip_link,
        dof2: 0,
        axis2: 3,
        coeff: model.dip_ratio,
        offset: 0.0,
    });
    let s = cfg.sensor;
    let mut sym = |a: f64| (2.0 * rng.uniform() - 1.0) * a;
    let bias_f = Vec3::new(
        sym(s.force_bias_n),
        sym(s.force_bias_n),
        sym(s.force_bias_n),
    );
    let bias_m = Vec3::new(
        sym(s.torque_bias_nmm),
        sym(s.torque_bias_nmm),
        sym(s.torque_bias_nmm),
    );
    Ok(SimFinger {
        model: model.clone(),
        links: [l0, l1, l2, l3],
        joints: [j0, j1, j2, j3],
        tip,
        bias_f,
        bias_m,
        filt_f: bias_f,
        filt_m: bias_m,
        last_fn: 0.0,
        last_n: Vector::ZERO,
        torsion: Vector::ZERO,
        spin: 0.0,
    })
}
