//! Open-loop A/B check against another simulator: replays the actions of a trace (the layout of
//! `selftransfer eval --trace`: episode, t, reward, observation before the step, action) on one
//! of our locomotion envs from the trace's first state (its joint angles, read back from the
//! scaled positions of the first observation, at rest), and prints our observations beside the trace's, step by step,
//! with the RMS difference of the entries that carry the motion, and our contact points with the
//! floor after each step (`cK`: entry K of the observation's contact block; force in N). With a trace written by
//! results/hopper-zoo/replay_on_pybullet.py (PyBullet started in our reset state), it shows where
//! our dynamics leave PyBullet's.
//!
//! cargo run --release -p selftransfer-envs --example replay -- ENV TRACE.csv [STEPS]
//!
//! ENV is hopper, walker2d, halfcheetah or ant; a trace of its `+time` variant also fits (the
//! time feature is ignored).

use std::error::Error;

use selftransfer_envs::locomotion::{Walker, ant, halfcheetah, hopper, walker2d};
use selftransfer_envs::{Env, Primitive};

fn main() -> Result<(), Box<dyn Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [env_name, path, rest @ ..] = args.as_slice() else {
        return Err("usage: replay ENV TRACE.csv [STEPS]".into());
    };
    let steps: usize = rest.first().map_or(Ok(usize::MAX), |s| s.parse())?;
    let build: fn() -> Walker = match env_name.as_str() {
        "hopper" => hopper,
        "walker2d" => walker2d,
        "halfcheetah" => halfcheetah,
        "ant" => ant,
        other => return Err(format!("not a locomotion env: {other}").into()),
    };
    let mut env = build();
    let (obs_dim, act_dim) = (env.spec().obs_dim(), env.spec().act_dim());
    let text = std::fs::read_to_string(path)?;
    let rows: Vec<Vec<f64>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.trim().parse()).collect())
        .collect::<Result<_, _>>()?;
    let rows: Vec<&Vec<f64>> = rows.iter().filter(|r| r[0] == 0.0).take(steps).collect();
    let Some(first) = rows.first() else {
        return Err(format!("{path}: no rows of episode 0").into());
    };
    // The trace's observation may carry a time feature after ours.
    let trace_obs_dim = first.len().saturating_sub(3 + act_dim);
    if trace_obs_dim < obs_dim || trace_obs_dim > obs_dim + 1 {
        return Err(format!("{path}: rows do not fit {env_name}'s spaces").into());
    }

    let mut obs = vec![0.0f32; obs_dim];
    env.reset(Some(0), &mut obs);
    // p = 2 (q − mid) / (hi − lo), the interleaved joint block from obs[8] (spec §1.6).
    let angles: Vec<f32> = env
        .joint_ranges()
        .iter()
        .enumerate()
        .map(|(i, [lo, hi])| 0.5 * (lo + hi) + 0.5 * first[3 + 8 + 2 * i] as f32 * (hi - lo))
        .collect();
    env.set_joint_angles(&angles, &mut obs);
    // Torso z, pitch, then the joint positions: the entries that show the motion.
    let watched: Vec<usize> = [0, 7]
        .into_iter()
        .chain((8..obs_dim).step_by(2).take(act_dim))
        .collect();
    println!("t   reward ours/theirs   then z, pitch, p of each joint: ours/theirs");
    let mut squared = vec![0.0; watched.len()];
    for (t, row) in rows.iter().enumerate() {
        let theirs_obs = &row[3..3 + obs_dim];
        let action: Vec<f32> = row[3 + trace_obs_dim..].iter().map(|&a| a as f32).collect();
        let cells: Vec<String> = watched
            .iter()
            .map(|&i| format!("{:6.2}/{:6.2}", obs[i], theirs_obs[i]))
            .collect();
        for (s, &i) in squared.iter_mut().zip(&watched) {
            *s += (f64::from(obs[i]) - theirs_obs[i]).powi(2);
        }
        let outcome = env.step(&action, &mut obs);
        let mut shapes = Vec::new();
        if let Some(scene) = env.scene() {
            scene.primitives(&mut shapes);
        }
        let foot = match shapes.last() {
            Some(Primitive::Capsule { a, b, .. }) => {
                format!("{:6.3},{:6.3} {:6.3},{:6.3}", a[0], a[2], b[0], b[2])
            }
            _ => String::new(),
        };
        let contacts: Vec<String> = env
            .contact_points()
            .iter()
            .map(|c| {
                format!(
                    "c{}@({:.3},{:.3}) d {:.1}mm N {:.0} f {:.0}",
                    c.link,
                    c.point[0],
                    c.point[2],
                    c.distance * 1000.0,
                    c.normal_force,
                    c.friction_force
                )
            })
            .collect();
        println!(
            "{t:3} {:6.2}/{:6.2}  {}  low {:6.3} last {foot} | {}",
            outcome.reward,
            row[2],
            cells.join("  "),
            env.lowest_point_z(),
            contacts.join(" | ")
        );

        if outcome.terminated {
            println!("(ours terminated)");
            break;
        }
    }
    let rms: Vec<String> = squared
        .iter()
        .map(|s| format!("{:.3}", (s / rows.len() as f64).sqrt()))
        .collect();
    println!("RMS difference (z, pitch, joints): {}", rms.join(" "));
    Ok(())
}
