//! The reward terms shared by the four tasks (spec §1.7), as plain functions of the state, so
//! that each can be checked on constructed values.

/// Coefficients of spec §1.7, identical for the four envs.
pub const ELECTRICITY_COST: f64 = -2.0;
pub const STALL_TORQUE_COST: f64 = -0.1;
pub const JOINTS_AT_LIMIT_COST: f64 = -0.1;
/// |p| above this counts as "at limit" (p = ±1 at the limits).
pub const AT_LIMIT_THRESHOLD: f32 = 0.99;
/// The walk target, 1 km ahead along +x (spec §1.6 item 4).
pub const WALK_TARGET: [f64; 2] = [1000.0, 0.0];

/// The terms of one step's reward; `total()` is the reward.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RewardTerms {
    pub alive: f64,
    pub progress: f64,
    /// Electricity plus stall-torque cost.
    pub electricity: f64,
    pub joints_at_limit: f64,
}

impl RewardTerms {
    pub fn total(&self) -> f64 {
        // feet_collision_cost is always 0 in pybullet (spec §1.7 item 9).
        self.alive + self.progress + self.electricity + self.joints_at_limit
    }
}

/// Potential = −(distance from the body's (x, y) to the walk target) / dt; progress is its
/// change over one step.
pub fn potential(body_xy: [f64; 2], dt: f64) -> f64 {
    let dx = WALK_TARGET[0] - body_xy[0];
    let dy = WALK_TARGET[1] - body_xy[1];
    -(dx * dx + dy * dy).sqrt() / dt
}

/// −2·mean|a_i·s_i| − 0.1·mean a_i², with s_i = 0.1·q̇_i (the raw action, spec §1.7 item 7).
pub fn electricity_cost(action: &[f32], joint_speeds: &[f32]) -> f64 {
    let n = action.len() as f64;
    let power: f64 = action
        .iter()
        .zip(joint_speeds)
        .map(|(&a, &s)| (f64::from(a) * f64::from(s)).abs())
        .sum();
    let stall: f64 = action.iter().map(|&a| f64::from(a).powi(2)).sum();
    ELECTRICITY_COST * power / n + STALL_TORQUE_COST * stall / n
}

/// −0.1 per joint whose scaled position |p| exceeds 0.99 (spec §1.7 item 8).
pub fn joints_at_limit_cost(joint_positions: &[f32]) -> f64 {
    let at_limit = joint_positions
        .iter()
        .filter(|p| p.abs() > AT_LIMIT_THRESHOLD)
        .count();
    JOINTS_AT_LIMIT_COST * at_limit as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn electricity_cost_matches_hand_computation() {
        // mean|a s| = (|0.5*0.2| + |-1*0.3| + 0)/3 = 0.4/3; mean a^2 = (0.25+1+0)/3.
        let cost = electricity_cost(&[0.5, -1.0, 0.0], &[0.2, 0.3, 7.0]);
        let expected = -2.0 * 0.4 / 3.0 - 0.1 * 1.25 / 3.0;
        assert!((cost - expected).abs() < 1e-7, "{cost} vs {expected}");
        assert_eq!(electricity_cost(&[0.0; 4], &[1.0; 4]), 0.0);
    }

    #[test]
    fn joints_at_limit_counts_strictly_beyond_threshold() {
        assert_eq!(joints_at_limit_cost(&[0.0, 0.99, -0.5]), 0.0);
        let cost = joints_at_limit_cost(&[1.0, -0.995, 0.2, 1.7]);
        assert!((cost + 0.3).abs() < 1e-12);
    }

    #[test]
    fn progress_is_speed_towards_the_target() {
        let dt = 0.0165;
        // Moving 1 cm towards the target in one step: progress = 0.01/dt.
        let p0 = potential([0.0, 0.0], dt);
        let p1 = potential([0.01, 0.0], dt);
        assert!((p1 - p0 - 0.01 / dt).abs() < 1e-6);
        // A sideways step barely changes the distance.
        let side = potential([0.0, 0.01], dt) - p0;
        assert!(side.abs() < 1e-5, "{side}");
        assert!((p0 + 1000.0 / dt).abs() < 1e-9);
    }

    #[test]
    fn total_sums_the_terms() {
        let terms = RewardTerms {
            alive: 1.0,
            progress: 0.5,
            electricity: -0.25,
            joints_at_limit: -0.1,
        };
        assert!((terms.total() - 1.15).abs() < 1e-12);
    }
}
