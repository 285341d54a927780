//! `env list`, `env info`, `eval --random/--zero`, `bench envs` and `render` on every
//! registered environment, end to end.

use selftransfer_e2e::{run, run_ok, stdout_json};

fn names() -> Vec<String> {
    String::from_utf8(run_ok(&["env", "list"]).stdout)
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect()
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Frames of a GIF file: (logical width, height, frame count).
fn decode_gif(path: &std::path::Path) -> (u16, u16, usize) {
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::Indexed);
    let mut d = opts
        .read_info(std::fs::File::open(path).unwrap())
        .expect("a GIF");
    let (w, h) = (d.width(), d.height());
    let mut n = 0;
    while d.read_next_frame().unwrap().is_some() {
        n += 1;
    }
    (w, h, n)
}

#[test]
fn every_registered_env_lists_describes_and_evaluates() {
    let names = names();
    assert!(names.iter().any(|n| n == "pendulum"), "{names:?}");
    for name in &names {
        let info: serde_json::Value =
            serde_json::from_slice(&run_ok(&["env", "info", name]).stdout).unwrap();
        assert_eq!(info["name"], name.as_str());
        let obs = info["observation_space"]["low"].as_array().unwrap().len();
        let act = info["action_space"]["high"].as_array().unwrap().len();
        assert!(obs > 0 && act > 0, "{name}: {info}");
        let limit = info["max_episode_steps"].as_f64().unwrap();
        assert!(limit > 0.0, "{name}");
        for how in ["--random", "--zero"] {
            let s = stdout_json(&run_ok(&[
                "eval",
                "--env",
                name,
                how,
                "--episodes",
                "2",
                "--seed",
                "4",
                "--json",
            ]));
            assert_eq!(s["episodes"], 2, "{name} {how}");
            assert!(
                s["mean_return"].as_f64().unwrap().is_finite(),
                "{name} {how}"
            );
            let len = s["mean_length"].as_f64().unwrap();
            assert!(len >= 1.0 && len <= limit, "{name} {how}: length {len}");
        }
    }
}

#[test]
fn an_unknown_env_is_a_clear_error() {
    let out = run(&["env", "info", "mars"]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("unknown environment \"mars\""), "{err}");
    assert!(
        err.contains("pendulum"),
        "the error lists the known ones: {err}"
    );
    let out = run(&["eval", "--env", "mars", "--random"]);
    assert!(stderr(&out).contains("unknown environment"));
}

#[test]
fn bench_envs_prints_one_json_line_per_env() {
    let names = names();
    let out = run_ok(&["bench", "envs", "--seconds", "0.2", "--json"]);
    let lines: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let envs: Vec<&str> = lines.iter().map(|l| l["env"].as_str().unwrap()).collect();
    assert_eq!(envs, names);
    for l in &lines {
        assert!(l["steps_per_sec"].as_f64().unwrap() > 0.0, "{l}");
    }
    // One chosen env, and the table form.
    let out = run_ok(&["bench", "envs", "--env", "pendulum", "--seconds", "0.1"]);
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(table.lines().next().unwrap().contains("steps/s"), "{table}");
    assert_eq!(table.lines().count(), 2, "{table}");
    assert!(table.lines().nth(1).unwrap().starts_with("pendulum"));
}

#[test]
fn render_refuses_what_it_cannot_draw_or_write() {
    let dir = tempfile::tempdir().unwrap();
    let gif = dir.path().join("p.gif");
    let out = run(&[
        "render",
        "--env",
        "pendulum",
        "--random",
        "--out",
        gif.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("has no scene"), "{}", stderr(&out));
    assert!(!gif.exists());

    let png = dir.path().join("p.png");
    let out = run(&["render", "--env", "pendulum", "--random", "--out"]);
    assert!(!out.status.success(), "--out needs a value");
    let out = run(&[
        "render",
        "--env",
        "hopper",
        "--random",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(
        stderr(&out).contains("must name a .gif"),
        "{}",
        stderr(&out)
    );

    let missing = dir.path().join("no-such-run");
    let out = run(&[
        "render",
        "--env",
        "hopper",
        "--checkpoint",
        missing.to_str().unwrap(),
        "--out",
        gif.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("no-such-run"), "{}", stderr(&out));
    assert!(!gif.exists());

    let out = run(&[
        "render",
        "--env",
        "mars",
        "--zero",
        "--out",
        gif.to_str().unwrap(),
    ]);
    assert!(stderr(&out).contains("unknown environment"));
}

/// Needs the `hopper` environment; says so and passes while it is not registered.
#[test]
fn render_random_hopper_writes_a_gif_of_the_eval_episode() {
    if !names().iter().any(|n| n == "hopper") {
        eprintln!("skipped: no hopper environment registered");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let gif = dir.path().join("sub/hopper.gif");
    let s = stdout_json(&run_ok(&[
        "render",
        "--env",
        "hopper",
        "--random",
        "--seed",
        "2",
        "--episodes",
        "3",
        "--out",
        gif.to_str().unwrap(),
        "--json",
    ]));
    let lengths: Vec<u64> = s["lengths"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_u64().unwrap())
        .collect();
    assert_eq!(lengths.len(), 3, "{s}");
    let steps = s["steps"].as_u64().unwrap();
    assert_eq!(steps, lengths.iter().sum::<u64>());
    let frames = s["frames"].as_u64().unwrap();
    // Per episode: the reset state, every 2nd step, and the last one.
    let expected: u64 = lengths.iter().map(|l| l / 2 + 1 + l % 2).sum();
    assert_eq!(frames, expected, "{s}");
    assert_eq!(
        s["bytes"].as_u64().unwrap(),
        std::fs::metadata(&gif).unwrap().len()
    );
    assert_eq!(decode_gif(&gif), (320, 240, frames as usize));

    // The same episodes as `eval` with the same seed.
    let e = stdout_json(&run_ok(&[
        "eval",
        "--env",
        "hopper",
        "--random",
        "--episodes",
        "3",
        "--seed",
        "2",
        "--json",
    ]));
    assert_eq!(e["mean_length"].as_f64().unwrap(), steps as f64 / 3.0);
    let (a, b) = (
        e["mean_return"].as_f64().unwrap(),
        s["return"].as_f64().unwrap(),
    );
    assert!((a - b).abs() <= 1e-9 * a.abs().max(1.0), "{a} vs {b}");

    // Other sizes, frame rates and a step cap.
    let small = dir.path().join("small.gif");
    let s = stdout_json(&run_ok(&[
        "render",
        "--env",
        "hopper",
        "--zero",
        "--max-steps",
        "7",
        "--frame-every",
        "3",
        "--size",
        "160x120",
        "--out",
        small.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(
        (s["steps"].as_u64(), s["frames"].as_u64()),
        (Some(7), Some(4))
    );
    assert_eq!(decode_gif(&small), (160, 120, 4));
}
