//! The three motors' dynamics and the friction-wheel insertion drive.
//!
//! * Motor model: each motor tracks the (limit-clamped) commanded velocity with a first-order
//!   lag of time constant [`MOTOR_TIME_CONSTANT_S`] (backward-Euler step), then integrates its
//!   position; positions stay inside the limits. The encoders read these positions exactly.
//! * Friction wheels: the wheel surface speed (q3 rate) is the target speed of a velocity motor
//!   on the shaft's axial degree of freedom whose force is bounded by the Coulomb limit
//!   mu N ([`WheelConfig`]): under a larger resistance the wheels slip and the encoder's q3
//!   runs ahead of the true insertion.

use endotwin_hal::MotorLimits;

use crate::config::WheelConfig;

/// Time constant of the motors' velocity response, in seconds.
pub const MOTOR_TIME_CONSTANT_S: f64 = 0.02;

/// Positions and velocities of the three motors.
#[derive(Debug, Clone, PartialEq)]
pub struct MotorModel {
    /// Positions [q1 rad, q2 rad, q3 m].
    pub position: [f64; 3],
    /// Velocities [rad/s, rad/s, m/s].
    pub velocity: [f64; 3],
    limits: MotorLimits,
}

impl MotorModel {
    /// Motors at rest at `position` (clamped into the limits).
    pub fn new(limits: &MotorLimits, position: [f64; 3]) -> Self {
        let mut p = position;
        for (i, pi) in p.iter_mut().enumerate() {
            *pi = pi.clamp(
                limits.position_min[i].min(limits.position_max[i]),
                limits.position_max[i].max(limits.position_min[i]),
            );
        }
        Self {
            position: p,
            velocity: [0.0; 3],
            limits: limits.clone(),
        }
    }

    /// Advances by `dt_s` towards the commanded velocity.
    pub fn step(&mut self, cmd: [f64; 3], dt_s: f64) {
        let target = self.limits.clamp(&self.position, cmd, dt_s);
        let a = dt_s / (MOTOR_TIME_CONSTANT_S + dt_s);
        let mut v = [0.0; 3];
        for i in 0..3 {
            v[i] = self.velocity[i] + a * (target[i] - self.velocity[i]);
        }
        let v = self.limits.clamp(&self.position, v, dt_s);
        for (x, vi) in self.position.iter_mut().zip(&v) {
            *x += vi * dt_s;
        }
        self.velocity = v;
    }
}

/// The Coulomb limit of the wheel drive, mu N, in newtons (two wheels squeeze the shaft
/// with N each side; the limit counts the pair as one contact force N, as configured).
pub fn wheel_force_limit_n(cfg: &WheelConfig) -> f64 {
    (cfg.friction_coefficient * cfg.normal_force_n).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_order_lag_reaches_command() {
        let lim = MotorLimits {
            position_min: [-3.0, -3.0, 0.0],
            position_max: [3.0, 3.0, 2.0],
            velocity_max: [2.0, 2.0, 0.05],
        };
        let mut m = MotorModel::new(&lim, [0.0, 0.0, 0.1]);
        for _ in 0..10 {
            m.step([1.0, 0.0, 0.02], 0.002);
        }
        // After one time constant: 1 - exp(-1) = 0.632 (backward Euler: 1 - 1.1^-10 = 0.614).
        assert!(
            m.velocity[0] > 0.6 && m.velocity[0] < 0.64,
            "{}",
            m.velocity[0]
        );
        for _ in 0..1000 {
            m.step([5.0, 0.0, 0.02], 0.002);
        }
        assert!((m.velocity[0] - 2.0).abs() < 1e-6 || m.position[0] >= 3.0 - 1e-9);
        assert!(m.position[0] <= 3.0 + 1e-12);
    }
}
