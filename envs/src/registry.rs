use crate::locomotion::{ant, halfcheetah, hopper, walker2d};
use crate::{Env, Pendulum, TimeLimit};

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("unknown environment {name:?}; known: {}", names().join(", "))]
    Unknown { name: String },
}

/// (registry name, aliases, constructor)
type Entry = (&'static str, &'static [&'static str], fn() -> Box<dyn Env>);

const REGISTRY: &[Entry] = &[
    ("pendulum", &["Pendulum-v1"], || {
        Box::new(TimeLimit::new(Pendulum::new()))
    }),
    ("hopper", &["HopperBulletEnv-v0"], || {
        Box::new(TimeLimit::new(hopper()))
    }),
    ("walker2d", &["Walker2DBulletEnv-v0"], || {
        Box::new(TimeLimit::new(walker2d()))
    }),
    ("halfcheetah", &["HalfCheetahBulletEnv-v0"], || {
        Box::new(TimeLimit::new(halfcheetah()))
    }),
    ("ant", &["AntBulletEnv-v0"], || {
        Box::new(TimeLimit::new(ant()))
    }),
];

/// Names of every registered environment.
pub fn names() -> Vec<&'static str> {
    REGISTRY.iter().map(|(name, _, _)| *name).collect()
}

/// Builds an environment, wrapped in its time limit, by name or alias (case-insensitive).
pub fn make(name: &str) -> Result<Box<dyn Env>, EnvError> {
    REGISTRY
        .iter()
        .find(|(n, aliases, _)| {
            n.eq_ignore_ascii_case(name) || aliases.iter().any(|a| a.eq_ignore_ascii_case(name))
        })
        .map(|(_, _, build)| build())
        .ok_or_else(|| EnvError::Unknown {
            name: name.to_owned(),
        })
}
