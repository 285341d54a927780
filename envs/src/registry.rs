use crate::locomotion::{ant, halfcheetah, hopper, walker2d};
use crate::{Env, Pendulum, TimeFeature, TimeLimit};

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error(
        "unknown environment {name:?}; known: {} (each also as NAME+time, which observes the time left)",
        names().join(", ")
    )]
    Unknown { name: String },
}

/// (registry name, aliases, constructor)
type Entry = (&'static str, &'static [&'static str], fn() -> Box<dyn Env>);

/// Suffix of the variant whose observation ends with the time feature (`hopper+time`).
pub const TIME_FEATURE_SUFFIX: &str = "+time";

/// Each environment and its `+time` variant: `NAME+time` observes `1 - t / T` as well.
/// (`concat!` takes only literals, so the suffix is spelled out here.)
macro_rules! entries {
    ($(($name:literal, $alias:literal, $build:expr)),* $(,)?) => {
        &[$(
            ($name, &[$alias], || Box::new(TimeLimit::new($build))),
            (concat!($name, "+time"), &[concat!($alias, "+time")], || {
                Box::new(TimeFeature::new(TimeLimit::new($build), concat!($name, "+time")))
            }),
        )*]
    };
}

const REGISTRY: &[Entry] = entries![
    ("pendulum", "Pendulum-v1", Pendulum::new()),
    ("hopper", "HopperBulletEnv-v0", hopper()),
    ("walker2d", "Walker2DBulletEnv-v0", walker2d()),
    ("halfcheetah", "HalfCheetahBulletEnv-v0", halfcheetah()),
    ("ant", "AntBulletEnv-v0", ant()),
];

/// Names of every registered environment (each also has its `+time` variant).
pub fn names() -> Vec<&'static str> {
    REGISTRY
        .iter()
        .map(|(name, _, _)| *name)
        .filter(|name| !name.ends_with(TIME_FEATURE_SUFFIX))
        .collect()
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_env_has_a_time_feature_variant_one_dimension_wider() {
        for name in names() {
            let plain = make(name).unwrap();
            let timed = make(&format!("{name}{TIME_FEATURE_SUFFIX}")).unwrap();
            assert_eq!(timed.spec().name, format!("{name}+time"));
            assert_eq!(timed.spec().obs_dim(), plain.spec().obs_dim() + 1);
            assert_eq!(timed.spec().action_space, plain.spec().action_space);
            assert_eq!(
                make(timed.spec().name).unwrap().spec(),
                timed.spec(),
                "the variant's name builds it again"
            );
        }
        assert!(make("HopperBulletEnv-v0+time").is_ok(), "aliases work too");
        assert!(make("hopper+time+time").is_err());
    }
}
