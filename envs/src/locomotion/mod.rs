//! The PyBullet locomotion benchmarks (HopperBulletEnv-v0, Walker2DBulletEnv-v0,
//! HalfCheetahBulletEnv-v0, AntBulletEnv-v0) on rapier3d, following
//! ../shared/specs/locomotion.md; docs/ENVIRONMENTS.md records the choices the spec leaves open.

mod ant;
mod halfcheetah;
mod hopper;
mod reward;
mod robot;
#[cfg(test)]
mod tests;
mod walker;
mod walker2d;

pub use ant::ant;
pub use halfcheetah::halfcheetah;
pub use hopper::hopper;
pub use reward::{RewardTerms, electricity_cost, joints_at_limit_cost, potential};
pub use walker::{CONTROL_DT, ContactPoint, GRAVITY, Walker};
pub use walker2d::walker2d;

/// Every task's time limit (spec §1.1).
pub const MAX_EPISODE_STEPS: u32 = 1000;
