//! Joint impedance: `τ = K (q_cmd − q) − D q̇`, saturated at the actuator torque limits.

use serde::{Deserialize, Serialize};

/// Joint impedance gains per actuated joint (abduction, MCP, PIP).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImpedanceGains {
    /// N·m/rad.
    pub stiffness: [f64; 3],
    /// N·m·s/rad.
    pub damping: [f64; 3],
}

impl Default for ImpedanceGains {
    fn default() -> Self {
        ImpedanceGains {
            stiffness: [4.0, 8.0, 2.0],
            damping: [0.028, 0.057, 0.017],
        }
    }
}

/// Impedance torques plus a feed-forward, saturated together.
pub fn torques_with_feedforward(
    gains: &ImpedanceGains,
    q_cmd: &[f64; 3],
    q: &[f64; 3],
    qd: &[f64; 3],
    tau_ff: &[f64; 3],
    limits: &[f64; 3],
) -> ([f64; 3], bool) {
    let mut tau = [0.0; 3];
    let mut saturated = false;
    for j in 0..3 {
        let t = gains.stiffness[j] * (q_cmd[j] - q[j]) - gains.damping[j] * qd[j] + tau_ff[j];
        let t = if t.is_finite() { t } else { 0.0 };
        let c = t.clamp(-limits[j], limits[j]);
        saturated |= c != t;
        tau[j] = c;
    }
    (tau, saturated)
}

/// Joint torques, N·m, and whether any hit its limit.
pub fn torques(
    gains: &ImpedanceGains,
    q_cmd: &[f64; 3],
    q: &[f64; 3],
    qd: &[f64; 3],
    limits: &[f64; 3],
) -> ([f64; 3], bool) {
    torques_with_feedforward(gains, q_cmd, q, qd, &[0.0; 3], limits)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spring_damper_with_limits() {
        let g = ImpedanceGains {
            stiffness: [1.0; 3],
            damping: [0.1; 3],
        };
        let (t, sat) = torques(&g, &[0.1, 0.0, 2.0], &[0.0; 3], &[0.0, 1.0, 0.0], &[0.5; 3]);
        assert!((t[0] - 0.1).abs() < 1e-12);
        assert!((t[1] + 0.1).abs() < 1e-12);
        assert_eq!(t[2], 0.5);
        assert!(sat);
    }
}
