use super::*;

fn spec(text: &str) -> ExperimentSpec {
    toml::from_str(text).unwrap()
}

#[test]
fn the_grid_is_the_product_of_envs_variants_and_seeds() {
    let s = spec(
        r#"
            name = "t"
            envs = ["pendulum"]
            seeds = [0, 1]
            steps = 500
            args = { checkpoint-every-steps = 100 }
            [[method]]
            method = "sac"
            [[method]]
            method = "st-ppr"
            advisor-episodes = 2
            psi = [0.1, 0.2]
            "#,
    );
    let runs = s.plan().unwrap();
    assert_eq!(runs.len(), 6);
    let labels: Vec<_> = runs.iter().map(|r| r.label.as_str()).collect();
    assert_eq!(
        labels,
        [
            "sac",
            "sac",
            "st-ppr I=2 psi=0.1",
            "st-ppr I=2 psi=0.1",
            "st-ppr I=2 psi=0.2",
            "st-ppr I=2 psi=0.2"
        ]
    );
    let r = &runs[5];
    assert_eq!(r.id, "pendulum/st-ppr_I2_psi0.2/seed1");
    assert_eq!(r.config.psi, 0.2);
    assert_eq!(r.config.self_transfer.advisor_episodes, 2);
    assert_eq!(r.config.seed, 1);
    assert_eq!(r.config.steps, 500);
    assert_eq!(r.config.threads, 1);
    assert_eq!(r.config.checkpoint_every_steps, 100);
}

#[test]
fn env_args_apply_to_their_env_and_methods_can_be_limited_to_envs() {
    let s = spec(
        r#"
            name = "t"
            envs = ["pendulum", "hopper"]
            seeds = [3]
            steps = 500
            [env_args.hopper]
            steps = 900
            [[method]]
            method = "sac"
            [[method]]
            method = "st-pi"
            envs = ["hopper"]
            same-init = true
            "#,
    );
    let runs = s.plan().unwrap();
    let steps: Vec<_> = runs
        .iter()
        .map(|r| (r.id.as_str(), r.config.steps))
        .collect();
    assert_eq!(
        steps,
        [
            ("pendulum/sac/seed3", 500),
            ("hopper/sac/seed3", 900),
            ("hopper/st-pi_same-init/seed3", 900)
        ]
    );
    assert!(runs[2].config.self_transfer.same_init);
}

#[test]
fn cluster_runs_are_planned_with_their_pool_and_labelled() {
    let s = spec(
        r#"
            name = "t"
            envs = ["pendulum"]
            seeds = [0]
            steps = 500
            [[method]]
            method = "st-pi"
            [[method]]
            method = "st-pi"
            command = "cluster"
            actors = 2
            "#,
    );
    let runs = s.plan().unwrap();
    let got: Vec<_> = runs
        .iter()
        .map(|r| (r.id.as_str(), r.subcommand.as_str(), r.label.as_str()))
        .collect();
    assert_eq!(
        got,
        [
            ("pendulum/st-pi/seed0", "train", "st-pi"),
            (
                "pendulum/st-pi_actors2_cluster/seed0",
                "cluster",
                "st-pi actors=2 cluster"
            )
        ]
    );
    assert!(runs[1].args.windows(2).any(|w| w == ["--actors", "2"]));
    // A pool flag is not a `train` flag, and an unknown command is refused.
    let embedded_pool = spec(
        r#"
            name = "t"
            envs = ["pendulum"]
            seeds = [0]
            steps = 500
            [[method]]
            method = "sac"
            actors = 2
            "#,
    );
    assert!(embedded_pool.plan().is_err());
    let unknown = spec(
        r#"
            name = "t"
            envs = ["pendulum"]
            seeds = [0]
            steps = 500
            [[method]]
            method = "sac"
            command = "serve"
            "#,
    );
    let e = unknown.plan().unwrap_err().to_string();
    assert!(e.contains("\"cluster\""), "{e}");
}

#[test]
fn bad_specs_are_clear_errors() {
    let bad_flag = spec(
        r#"
            name = "t"
            envs = ["pendulum"]
            seeds = [0]
            steps = 500
            [[method]]
            method = "sac"
            no-such-flag = 3
            "#,
    );
    let e = format!("{:#}", bad_flag.plan().unwrap_err());
    assert!(e.contains("no-such-flag"), "{e}");
    let bad_env = spec(
        r#"
            name = "t"
            envs = ["nowhere"]
            seeds = [0]
            steps = 500
            [[method]]
            method = "sac"
            "#,
    );
    assert!(bad_env.plan().is_err());
    let bad_method = spec(
        r#"
            name = "t"
            envs = ["pendulum"]
            seeds = [0]
            steps = 500
            [[method]]
            method = "st-nothing"
            "#,
    );
    assert!(bad_method.plan().is_err());
}

#[test]
fn steps_done_reads_the_last_metrics_row() {
    let dir = tempfile::tempdir().unwrap();
    assert_eq!(steps_done(dir.path()), 0);
    std::fs::write(
        dir.path().join("metrics.csv"),
        "episode,step,return\n1,200,-5\n2,400,-4\n",
    )
    .unwrap();
    assert_eq!(steps_done(dir.path()), 400);
}
