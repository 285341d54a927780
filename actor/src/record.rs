//! Episodes of a policy drawn from the side into an animated GIF (`selftransfer render`).

use std::path::Path;

use crate::{ActionChoice, ActionSelector, episode_seed};
use anyhow::{Context, Result, bail};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use selftransfer_envs::{Env, Scene};
use selftransfer_policy::{ActionScale, GaussianPolicy};
use selftransfer_render::{EpisodeRecorder, RecordOptions, ViewConfig};

/// What `render` did.
#[derive(Debug, serde::Serialize)]
pub struct RenderSummary {
    pub env: String,
    pub out: String,
    pub episodes: usize,
    /// Steps of all episodes.
    pub steps: u32,
    pub frames: u64,
    /// Mean return over the episodes.
    #[serde(rename = "return")]
    pub mean_return: f64,
    pub returns: Vec<f64>,
    pub lengths: Vec<u32>,
    /// Episodes that ended in a terminal state (the others hit the step limit).
    pub terminated: usize,
    pub bytes: usize,
    pub width: u32,
    pub height: u32,
    pub seconds_per_frame: f64,
}

/// `WIDTHxHEIGHT`, each 16 to 4096 pixels.
pub fn parse_size(s: &str) -> Result<(u32, u32)> {
    let parsed = s
        .split_once(['x', 'X'])
        .and_then(|(w, h)| Some((w.trim().parse().ok()?, h.trim().parse().ok()?)));
    match parsed {
        Some((w, h)) if (16..=4096).contains(&w) && (16..=4096).contains(&h) => Ok((w, h)),
        _ => bail!("--size must be WIDTHxHEIGHT with sides of 16 to 4096 pixels, got {s:?}"),
    }
}

/// Refuses output paths that cannot become a GIF file, before any work is done.
pub fn check_out_path(out: &Path) -> Result<()> {
    let is_gif = out
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("gif"));
    if !is_gif {
        bail!("--out must name a .gif file, got {}", out.display());
    }
    if out.is_dir() {
        bail!("--out {} is a folder", out.display());
    }
    // The nearest existing ancestor must be a folder (write_atomic creates the missing ones).
    let mut dir = out.parent();
    while let Some(d) = dir {
        if d.as_os_str().is_empty() || d.exists() {
            if !d.as_os_str().is_empty() && !d.is_dir() {
                bail!(
                    "cannot write {}: {} is not a folder",
                    out.display(),
                    d.display()
                );
            }
            break;
        }
        dir = d.parent();
    }
    Ok(())
}

/// The env's drawable state (a closure cannot name the lifetime that ties it to `env`).
fn scene_of<'a>(env: &'a dyn Env, name: &str) -> Result<&'a dyn Scene> {
    env.scene().ok_or_else(|| no_scene(name))
}

/// An error for environments that cannot be drawn, naming those that can.
fn no_scene(name: &str) -> anyhow::Error {
    let drawable: Vec<&str> = selftransfer_envs::names()
        .into_iter()
        .filter(|n| selftransfer_envs::make(n).is_ok_and(|e| e.scene().is_some()))
        .collect();
    anyhow::anyhow!(
        "environment {name:?} has no scene to draw; drawable environments: {}",
        if drawable.is_empty() {
            "none yet".to_owned()
        } else {
            drawable.join(", ")
        }
    )
}

/// Pause after each episode but the last (the last frame holds `RecordOptions::hold_seconds`).
const BETWEEN_EPISODES_SECONDS: f64 = 0.5;

/// Runs the first `episodes` episodes of `seed` (the episodes of `eval --seed S`: same reset
/// seeds, same action generator), each for at most `max_steps` steps, and encodes them one
/// after the other as a GIF in memory.
pub fn episodes(
    mut env: Box<dyn Env>,
    actor: Option<&dyn GaussianPolicy>,
    choice: ActionChoice,
    seed: u64,
    episodes: usize,
    max_steps: Option<u32>,
    opts: &RecordOptions,
) -> Result<(Vec<u8>, RenderSummary)> {
    let spec = env.spec().clone();
    if env.scene().is_none() {
        return Err(no_scene(spec.name));
    }
    if episodes == 0 {
        bail!("--episodes must be positive");
    }
    let limit = match max_steps {
        Some(0) => bail!("--max-steps must be positive"),
        Some(n) => n.min(spec.max_episode_steps),
        None => spec.max_episode_steps,
    };
    let scale = ActionScale::new(
        spec.action_space.low.clone(),
        spec.action_space.high.clone(),
    );
    let (mut obs, mut action, mut env_action) = (
        vec![0.0; spec.obs_dim()],
        vec![0.0; spec.act_dim()],
        vec![0.0; spec.act_dim()],
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut selector = ActionSelector::new(spec.act_dim());
    let mut rec = EpisodeRecorder::new(opts, Vec::new()).context("starting the GIF")?;
    let (mut returns, mut lengths, mut terminated) = (Vec::new(), Vec::new(), 0);
    for k in 0..episodes {
        if k > 0 {
            rec.end_episode(BETWEEN_EPISODES_SECONDS);
        }
        env.reset(Some(episode_seed(seed, k as u64)), &mut obs);
        rec.capture(scene_of(env.as_ref(), spec.name)?, false)?;
        let (mut steps, mut episode_return) = (0u32, 0.0);
        loop {
            selector.select(choice, actor, None, &obs, &mut rng, &mut action);
            env_action.copy_from_slice(&action);
            scale.to_env(&mut env_action);
            let out = env.step(&env_action, &mut obs);
            steps += 1;
            episode_return += out.reward;
            let last = out.done() || steps >= limit;
            rec.capture(scene_of(env.as_ref(), spec.name)?, last)?;
            if last {
                terminated += usize::from(out.terminated);
                break;
            }
        }
        returns.push(episode_return);
        lengths.push(steps);
    }
    let (bytes, frames) = rec.finish().context("finishing the GIF")?;
    let summary = RenderSummary {
        env: spec.name.to_owned(),
        out: String::new(),
        episodes,
        steps: lengths.iter().sum(),
        frames,
        mean_return: returns.iter().sum::<f64>() / episodes as f64,
        returns,
        lengths,
        terminated,
        bytes: bytes.len(),
        width: opts.view.width,
        height: opts.view.height,
        seconds_per_frame: opts.step_seconds * f64::from(opts.frame_every.max(1)),
    };
    Ok((bytes, summary))
}

/// Options for a view of `size` drawing every `frame_every`-th step.
pub fn options(size: (u32, u32), frame_every: u32) -> Result<RecordOptions> {
    if frame_every == 0 {
        bail!("--frame-every must be positive");
    }
    Ok(RecordOptions {
        view: ViewConfig::new(size.0, size.1),
        frame_every,
        ..RecordOptions::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_bad_ones_are_refused() {
        assert_eq!(parse_size("320x240").unwrap(), (320, 240));
        assert_eq!(parse_size("640X480").unwrap(), (640, 480));
        for bad in ["320", "x240", "0x240", "320x99999", "axb"] {
            assert!(parse_size(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn out_paths_must_be_gif_files_in_folders() {
        let dir = tempfile::tempdir().unwrap();
        assert!(check_out_path(&dir.path().join("a.gif")).is_ok());
        assert!(check_out_path(&dir.path().join("new/sub/a.GIF")).is_ok());
        assert!(check_out_path(Path::new("a.gif")).is_ok());
        let e = check_out_path(&dir.path().join("a.png")).unwrap_err();
        assert!(e.to_string().contains(".gif"), "{e}");
        let folder = dir.path().join("d.gif");
        std::fs::create_dir(&folder).unwrap();
        assert!(
            check_out_path(&folder)
                .unwrap_err()
                .to_string()
                .contains("folder")
        );
        let file = dir.path().join("f");
        std::fs::write(&file, b"").unwrap();
        let e = check_out_path(&file.join("x/a.gif")).unwrap_err();
        assert!(e.to_string().contains("not a folder"), "{e}");
    }

    /// A ball rolling forward at 1 m/s, ending (terminated) after `end` steps.
    struct Ball {
        spec: selftransfer_envs::EnvSpec,
        x: f32,
        t: u32,
        end: u32,
    }
    impl Ball {
        fn boxed(end: u32) -> Box<dyn Env> {
            let space = |n| selftransfer_envs::BoxSpace::new(vec![-1.0; n], vec![1.0; n]);
            Box::new(Self {
                spec: selftransfer_envs::EnvSpec {
                    name: "ball",
                    observation_space: space(1),
                    action_space: space(1),
                    max_episode_steps: 1000,
                },
                x: 0.0,
                t: 0,
                end,
            })
        }
    }
    impl selftransfer_render::Scene for Ball {
        fn primitives(&self, out: &mut Vec<selftransfer_render::Primitive>) {
            out.push(selftransfer_render::Primitive::Sphere {
                center: [self.x, 0.0, 0.2],
                radius: 0.2,
            });
        }
        fn focus(&self) -> [f32; 3] {
            [self.x, 0.0, 0.2]
        }
    }
    impl Env for Ball {
        fn spec(&self) -> &selftransfer_envs::EnvSpec {
            &self.spec
        }
        fn reset(&mut self, _seed: Option<u64>, obs: &mut [f32]) {
            (self.x, self.t) = (0.0, 0);
            obs[0] = 0.0;
        }
        fn step(&mut self, action: &[f32], obs: &mut [f32]) -> selftransfer_envs::StepOutcome {
            self.x += 0.0165;
            self.t += 1;
            obs[0] = self.x;
            selftransfer_envs::StepOutcome {
                reward: f64::from(action[0]),
                terminated: self.t >= self.end,
                truncated: false,
            }
        }
        fn scene(&self) -> Option<&dyn selftransfer_render::Scene> {
            Some(self)
        }
    }

    #[test]
    fn episodes_become_a_gif_until_they_end() {
        let opts = options((160, 120), 2).unwrap();
        let run = |choice, n, max, end| {
            episodes(Ball::boxed(end), None, choice, 3, n, max, &opts).unwrap()
        };
        let (bytes, s) = run(ActionChoice::Zero, 1, None, 9);
        assert_eq!((s.steps, s.frames, s.terminated), (9, 6, 1));
        assert_eq!(s.mean_return, 0.0);
        assert_eq!(bytes.len(), s.bytes);
        assert_eq!(&bytes[..6], b"GIF89a");
        assert_eq!(
            bytes,
            run(ActionChoice::Zero, 1, None, 9).0,
            "deterministic"
        );
        // --max-steps cuts each episode.
        let s = run(ActionChoice::Random, 1, Some(4), 50).1;
        assert_eq!((s.steps, s.frames, s.terminated), (4, 3, 0));
        // Three episodes of 5 steps: 4 frames each.
        let s = run(ActionChoice::Zero, 3, None, 5).1;
        assert_eq!(
            (s.episodes, s.steps, s.frames, s.terminated),
            (3, 15, 12, 3)
        );
        assert_eq!(s.lengths, [5, 5, 5]);
        for (n, max) in [(1, Some(0)), (0, None)] {
            let r = episodes(Ball::boxed(5), None, ActionChoice::Zero, 3, n, max, &opts);
            assert!(r.is_err());
        }
    }

    #[test]
    fn an_env_without_a_scene_is_a_clear_error() {
        let env = selftransfer_envs::make("pendulum").unwrap();
        let opts = RecordOptions::default();
        let e = episodes(env, None, ActionChoice::Random, 0, 1, None, &opts).unwrap_err();
        assert!(e.to_string().contains("has no scene"), "{e}");
    }
}
