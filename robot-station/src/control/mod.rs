//! The control pipeline of the paper (section II, Fig. 2) as one plain function over plain
//! data: [`Controller::tick`].
//!
//! Pure: no IO, no clock (time is an argument), no locks, no allocation after
//! [`Controller::new`]. The real-time loop, the lockstep simulator experiments, replay and
//! learning evaluation all call this one function.
//!
//! One tick, for every finger `i` of the hand:
//! 1. forward kinematics of the measured joints: `x_r`, the sensor frame;
//! 2. contact sensing from the fingertip wrench (sphere solution of ref. [19]): contact
//!    point, normal `n` (toward the object), `f_act`; contact on/off with hysteresis;
//! 3. grasp judgement, eq. (1)-(2): the grasping set `N`;
//! 4. IOP `T_k` from `x_o,k` and `T_{k-1}` from `x_o,k-1`, *both over the current set*, so a
//!    change of set never makes the other fingers jump, eq. (3)-(5);
//! 5. the constraint: `x_p = T_k T_{k-1}^{-1} x_g,k-1` (eq. 6), or `x_p = x_r` when the
//!    finger has just joined (footnote 2); `x_g = x_o − {(x_o − x_p)·n} n` (eq. 7); fingers
//!    outside `N` pass `x_o` through;
//! 6. grasp forces in equilibrium at the target strength, ramped on joins and leaves;
//! 7. admittance `x_cmd = x_g + K_p (f_cmd − f_act)`;
//! 8. IK to `q_cmd`, then joint impedance torques.
//!
//! Modes: [`ControlMode::Proposed`] (all of the above), [`ControlMode::NoConstraint`]
//! (step 5 replaced by `x_g = x_o`: the learning comparison C1/C2), and
//! [`ControlMode::Baseline`] (the paper's comparison: pure joint impedance following the
//! operator's joint angles; steps 3-7 are still computed for telemetry but do not act).

pub mod constraint;
pub mod contact;
pub mod fixture;
pub mod forces;
pub mod grasp;
pub use dexlink_common::ik;
pub mod impedance;
pub mod iop;
mod stages;

use dexlink_common::wire::ControlMode;
use dexlink_common::{FingerId, FingerMap, HandModel, Vec3};
use serde::{Deserialize, Serialize};

pub use contact::{ContactEstimate, Wrench};
pub use ik::IkConfig;
pub use impedance::ImpedanceGains;
pub use iop::{IopTranslation, Pose};

/// Controller settings. Defaults are the paper's where it gives them; what each dexlink
/// addition does and its measured effect: `lab/FINDINGS.md`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    pub mode: ControlMode,
    /// Release threshold m of eq. (2), mm (paper: 10).
    pub release_threshold_mm: f64,
    /// IOP translation: eq. (3) centroid, or the paper's experimental `d_k = x_o^in`.
    pub iop_translation: IopTranslation,
    /// With `Index`: the index drives `d_k` only once its contact has held this long since
    /// it joined (before, only on its measured ticks), s; 0: the paper's on every tick.
    pub iop_index_settle_s: f64,
    /// Target grasp strength: mean grasp force magnitude, N (paper: 3).
    pub grasp_strength_n: f64,
    /// Friction coefficient assumed for the friction-cone check.
    pub friction_mu: f64,
    /// Time for a joining finger's force share to ramp from 0 to 1 (and back on leaving), s.
    pub force_ramp_s: f64,
    /// Admittance gain K_p, mm/N (paper: 1).
    pub admittance_mm_per_n: f64,
    /// Saturation of the admittance displacement, mm.
    pub admittance_max_mm: f64,
    /// Admittance damping τ: `τ ẋ + x = K_p (f_cmd − f_act)`, s; 0: the paper's, at once.
    pub admittance_tau_s: f64,
    /// Integral gain on the internal part (zero net force and moment) of the force error,
    /// mm/(N·s), bounded by `admittance_max_mm`; 0: off.
    pub admittance_integral_mm_per_ns: f64,
    /// Feed the grasp force forward as joint torques, `τ_ff = Jᵀ f_cmd`.
    pub force_feedforward: bool,
    /// Contact on when the estimated normal force reaches this, N.
    pub contact_on_n: f64,
    /// Contact off when it falls below this, N.
    pub contact_off_n: f64,
    /// A grasping finger whose contact drops out keeps its normal, its place in `N` and its
    /// force share this long, s (eq. 2 still releases at once on a pull-away).
    pub contact_grace_s: f64,
    /// Load compensation: the load the grasping fingers measure together (Σ f_act,
    /// Σ p × f_act) low-passed with this τ and shared among them, s; 0: off.
    pub load_compensation_s: f64,
    /// Bound on the compensated load force, N (its moment: this × the grasp size, N·mm).
    pub load_max_n: f64,
    /// The normal of eq. (7) carried with the IOP's rotation and pulled toward the measured
    /// one with this τ, s; 0: the measured normal (eq. 7 literally).
    pub normal_follow_s: f64,
    /// Gravity compensation of the joint impedance, `τ_g = −Σ J_comᵀ m g` (every mode).
    pub gravity_compensation: bool,
    /// Gravity in the palm frame, m/s² (palm down); a hand on an arm needs its attitude.
    pub gravity_mps2: [f64; 3],
    pub ik: IkConfig,
    pub impedance: ImpedanceGains,
}

impl Default for ControlConfig {
    fn default() -> Self {
        ControlConfig {
            mode: ControlMode::Proposed,
            release_threshold_mm: 10.0,
            iop_translation: IopTranslation::Centroid,
            iop_index_settle_s: 0.02,
            grasp_strength_n: 3.0,
            friction_mu: 0.5,
            force_ramp_s: 0.2,
            admittance_mm_per_n: 1.0,
            admittance_max_mm: 8.0,
            admittance_tau_s: 0.1,
            admittance_integral_mm_per_ns: 0.0,
            force_feedforward: true,
            contact_on_n: 0.3,
            contact_off_n: 0.15,
            contact_grace_s: 0.1,
            load_compensation_s: 0.1,
            load_max_n: 2.0,
            normal_follow_s: 5.0,
            gravity_compensation: true,
            gravity_mps2: [0.0, 0.0, -9.81],
            ik: IkConfig::default(),
            impedance: ImpedanceGains::default(),
        }
    }
}

/// Error in a configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("control config: {0}")]
    Invalid(String),
    #[error("control config is not valid TOML: {0}")]
    Parse(#[from] toml::de::Error),
}

impl ControlConfig {
    /// The paper's method as it is written, none of dexlink's additions (each measured in
    /// the lab's findings, "What dexlink's controller adds"): eq. (7) with the measured
    /// normal, the experiments' `d_k = x_o^in` on every tick, the paper's figures (m = 10 mm,
    /// 3 N, `K_p = 1` mm/N applied at once), no force feed-forward, contact grace, load or
    /// gravity compensation, a joining finger's force share in one 4 ms period. What the
    /// paper does not give stays dexlink's: the joint impedance gains, the contact
    /// thresholds, the friction coefficient, the IK and the admittance's 8 mm bound.
    pub fn paper() -> ControlConfig {
        ControlConfig {
            mode: ControlMode::Proposed,
            release_threshold_mm: 10.0,
            iop_translation: IopTranslation::Index,
            iop_index_settle_s: 0.0,
            grasp_strength_n: 3.0,
            force_ramp_s: 0.004,
            admittance_mm_per_n: 1.0,
            admittance_tau_s: 0.0,
            admittance_integral_mm_per_ns: 0.0,
            force_feedforward: false,
            contact_grace_s: 0.0,
            load_compensation_s: 0.0,
            normal_follow_s: 0.0,
            gravity_compensation: false,
            ..ControlConfig::default()
        }
    }

    pub fn from_toml(text: &str) -> Result<ControlConfig, ConfigError> {
        let c: ControlConfig = toml::from_str(text)?;
        c.validate()?;
        Ok(c)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let pos = |v: f64, name: &str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ConfigError::Invalid(format!(
                    "{name} must be positive and finite, got {v}"
                )))
            }
        };
        pos(self.release_threshold_mm, "release_threshold_mm")?;
        pos(self.grasp_strength_n, "grasp_strength_n")?;
        pos(self.friction_mu, "friction_mu")?;
        pos(self.force_ramp_s, "force_ramp_s")?;
        pos(self.admittance_max_mm, "admittance_max_mm")?;
        if !(self.admittance_tau_s.is_finite() && (0.0..=1.0).contains(&self.admittance_tau_s)) {
            return Err(ConfigError::Invalid(format!(
                "admittance_tau_s must be in [0, 1] s, got {}",
                self.admittance_tau_s
            )));
        }
        if !(self.admittance_integral_mm_per_ns.is_finite()
            && self.admittance_integral_mm_per_ns >= 0.0)
        {
            return Err(ConfigError::Invalid(
                "admittance_integral_mm_per_ns must be >= 0".into(),
            ));
        }
        pos(self.contact_on_n, "contact_on_n")?;
        if !(self.admittance_mm_per_n.is_finite() && self.admittance_mm_per_n >= 0.0) {
            return Err(ConfigError::Invalid(
                "admittance_mm_per_n must be >= 0".into(),
            ));
        }
        if !(self.contact_off_n >= 0.0 && self.contact_off_n <= self.contact_on_n) {
            return Err(ConfigError::Invalid(
                "need 0 <= contact_off_n <= contact_on_n".into(),
            ));
        }
        if !(self.iop_index_settle_s.is_finite() && self.iop_index_settle_s >= 0.0) {
            return Err(ConfigError::Invalid(
                "iop_index_settle_s must be >= 0".into(),
            ));
        }
        if !(self.contact_grace_s.is_finite() && self.contact_grace_s >= 0.0) {
            return Err(ConfigError::Invalid("contact_grace_s must be >= 0".into()));
        }
        if !(self.load_compensation_s.is_finite() && self.load_compensation_s >= 0.0) {
            return Err(ConfigError::Invalid(
                "load_compensation_s must be >= 0".into(),
            ));
        }
        pos(self.load_max_n, "load_max_n")?;
        if !(self.normal_follow_s.is_finite() && self.normal_follow_s >= 0.0) {
            return Err(ConfigError::Invalid("normal_follow_s must be >= 0".into()));
        }
        if !self.gravity_mps2.iter().all(|g| g.is_finite()) {
            return Err(ConfigError::Invalid("gravity_mps2 must be finite".into()));
        }
        if self.ik.max_iters == 0 {
            return Err(ConfigError::Invalid("ik.max_iters must be >= 1".into()));
        }
        Ok(())
    }
}

/// What the tick needs from one finger.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FingerInput {
    /// Operator fingertip command x_o (palm frame, mm), after the jitter buffer.
    pub x_o: Vec3,
    /// False when the operator stream has no valid value for this finger: the last one holds.
    pub x_o_valid: bool,
    /// The operator's joint angles mapped to this finger, when known (baseline mode).
    pub q_o: Option<[f64; 3]>,
    /// Measured joint angles (abduction, MCP, PIP), rad.
    pub q: [f64; 3],
    /// Measured joint velocities, rad/s.
    pub qd: [f64; 3],
    /// Fingertip wrench, sensor frame: force on the fingertip (N), moment (N·mm) about the
    /// sensor origin.
    pub wrench: Wrench,
}

impl Default for FingerInput {
    fn default() -> Self {
        FingerInput {
            x_o: Vec3::zeros(),
            x_o_valid: false,
            q_o: None,
            q: [0.0; 3],
            qd: [0.0; 3],
            wrench: Wrench::default(),
        }
    }
}

/// Tick input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickInput {
    /// Monotonic time of this tick, ns (the controller's only notion of time).
    pub time_ns: u64,
    pub fingers: FingerMap<FingerInput>,
}

/// Everything the tick computed for one finger.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FingerOutput {
    pub in_contact: bool,
    pub grasping: bool,
    /// Joined the grasping set this tick (footnote 2 applied).
    pub joined: bool,
    pub x_r: Vec3,
    pub x_o: Vec3,
    pub x_p: Vec3,
    pub x_g: Vec3,
    pub x_cmd: Vec3,
    /// Contact point (palm frame), valid when in contact.
    pub contact_point: Vec3,
    /// Contact normal toward the object (palm frame); the last known one when out of contact.
    pub normal: Vec3,
    /// The normal eq. (7) used this tick: the contact normal carried with the IOP (see
    /// `ControlConfig::normal_follow_s`); zero when the finger is not constrained.
    pub n_g: Vec3,
    /// Fingertip force on the object, N (palm frame).
    pub f_act: Vec3,
    pub f_cmd: Vec3,
    /// eq. (1) for x_o and x_g, mm (0 without a contact normal).
    pub p_xo: f64,
    pub p_xg: f64,
    pub force_weight: f64,
    pub cone_margin: f64,
    pub q_cmd: [f64; 3],
    /// Joint torques of the impedance law plus the feed-forward, N·m.
    pub tau: [f64; 3],
    /// Feed-forward part Jᵀ f_cmd, N·m (zero when disabled or in the baseline).
    pub tau_ff: [f64; 3],
    pub ik_error_mm: f64,
    pub ik_unreachable: bool,
    pub torque_saturated: bool,
}

impl Default for FingerOutput {
    fn default() -> Self {
        FingerOutput {
            in_contact: false,
            grasping: false,
            joined: false,
            x_r: Vec3::zeros(),
            x_o: Vec3::zeros(),
            x_p: Vec3::zeros(),
            x_g: Vec3::zeros(),
            x_cmd: Vec3::zeros(),
            contact_point: Vec3::zeros(),
            normal: Vec3::zeros(),
            n_g: Vec3::zeros(),
            f_act: Vec3::zeros(),
            f_cmd: Vec3::zeros(),
            p_xo: 0.0,
            p_xg: 0.0,
            force_weight: 0.0,
            cone_margin: 0.0,
            q_cmd: [0.0; 3],
            tau: [0.0; 3],
            tau_ff: [0.0; 3],
            ik_error_mm: 0.0,
            ik_unreachable: false,
            torque_saturated: false,
        }
    }
}

/// Tick output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickOutput {
    pub time_ns: u64,
    pub fingers: FingerMap<FingerOutput>,
    /// IOP at this tick, when any finger grasps.
    pub iop: Option<Pose>,
    pub iop_degenerate: bool,
    pub n_grasping: usize,
    pub forces: forces::ForceSummary,
    /// The load compensated this tick (zero when off).
    pub load: forces::Load,
}

impl TickOutput {
    pub fn new(n_fingers: usize) -> TickOutput {
        TickOutput {
            time_ns: 0,
            fingers: FingerMap::splat(n_fingers, FingerOutput::default()),
            iop: None,
            iop_degenerate: false,
            n_grasping: 0,
            forces: forces::ForceSummary::default(),
            load: forces::Load::default(),
        }
    }
}

/// Counters the tick keeps (the only "logging" it does).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    pub ticks: u64,
    pub joins: u64,
    pub releases: u64,
    pub degenerate_iop: u64,
    pub ik_unreachable: u64,
    pub torque_saturated: u64,
    pub held_invalid_xo: u64,
    pub force_infeasible: u64,
}

/// Per-finger state carried from tick to tick.
#[derive(Clone, Copy, Debug, PartialEq)]
struct FingerState {
    x_o: Vec3,
    has_x_o: bool,
    x_g: Vec3,
    grasping: bool,
    in_contact: bool,
    normal: Vec3,
    force_weight: f64,
    q_cmd: [f64; 3],
    has_q_cmd: bool,
    /// Time the contact force was last seen, ns.
    last_contact_ns: Option<u64>,
    /// Measured contact time since the finger last joined the grasp, s (see
    /// `ControlConfig::iop_index_settle_s`); 0 while it is not grasping.
    settled_s: f64,
    /// Integral part of the admittance, mm (palm frame).
    adm_int: Vec3,
    /// The admittance displacement, low-passed by `admittance_tau_s`, mm (palm frame).
    adm_disp: Vec3,
    /// The normal of eq. (7) carried with the IOP (see `normal_follow_s`).
    n_int: Vec3,
}

/// The controller: configuration, hand model and the state between ticks.
#[derive(Clone, Debug)]
pub struct Controller {
    cfg: ControlConfig,
    hand: HandModel,
    state: FingerMap<FingerState>,
    last_time_ns: Option<u64>,
    /// Low-passed load the grasping fingers carry (see `load_compensation_s`).
    load: forces::Load,
    /// Each finger's link masses (for the gravity compensation), from the hand model.
    link_masses: FingerMap<[dexlink_common::hand::LinkMass; 3]>,
    pub counters: Counters,
}

impl Controller {
    pub fn new(hand: HandModel, cfg: ControlConfig) -> Result<Controller, ConfigError> {
        cfg.validate()?;
        let n = hand.n_fingers();
        let state = FingerMap::splat(
            n,
            FingerState {
                x_o: Vec3::zeros(),
                has_x_o: false,
                x_g: Vec3::zeros(),
                grasping: false,
                in_contact: false,
                normal: Vec3::zeros(),
                force_weight: 0.0,
                q_cmd: [0.0; 3],
                has_q_cmd: false,
                last_contact_ns: None,
                settled_s: 0.0,
                adm_int: Vec3::zeros(),
                adm_disp: Vec3::zeros(),
                n_int: Vec3::zeros(),
            },
        );
        let mut link_masses = FingerMap::splat(n, hand.finger(FingerId::THUMB).link_masses());
        for f in FingerId::all(n) {
            link_masses[f] = hand.finger(f).link_masses();
        }
        Ok(Controller {
            link_masses,
            cfg,
            hand,
            state,
            last_time_ns: None,
            load: forces::Load::default(),
            counters: Counters::default(),
        })
    }

    pub fn config(&self) -> &ControlConfig {
        &self.cfg
    }

    pub fn hand(&self) -> &HandModel {
        &self.hand
    }

    pub fn n_fingers(&self) -> usize {
        self.hand.n_fingers()
    }

    /// Switch mode between ticks (e.g. the lab's comparisons). State is kept.
    pub fn set_mode(&mut self, mode: ControlMode) {
        self.cfg.mode = mode;
    }

    /// One control tick, the stages of Fig. 2 in order (each in [`stages`]).
    /// Allocation-free; writes every field of `out`.
    pub fn tick(&mut self, input: &TickInput, out: &mut TickOutput) {
        debug_assert_eq!(input.fingers.len(), self.hand.n_fingers());
        let dt = match self.last_time_ns {
            Some(t) if input.time_ns > t => ((input.time_ns - t) as f64 * 1e-9).min(0.1),
            _ => 0.004,
        };
        self.last_time_ns = Some(input.time_ns);
        self.counters.ticks += 1;
        out.time_ns = input.time_ns;
        let mut s = stages::Scratch::new(self.hand.n_fingers(), dt);
        self.sense(input, out, &mut s); // 1-2: kinematics, contact sensing
        self.judge(input.time_ns, out, &mut s); // 3: grasp judgement, eq. (1)-(2)
        self.intended_pose(out, &mut s); // 4: IOP, eq. (3)-(5)
        self.constrain(out, &s); // 5: the constraint, eq. (6)-(7)
        self.grasp_forces(out, &mut s); // 6: equilibrium grasp forces
        self.admit(input, out, &s); // 7: admittance
        self.actuate(input, out, &s); // 8: IK, joint impedance
    }
}

#[cfg(test)]
mod tests;
