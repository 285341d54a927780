use super::*;
use clap::Parser;

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: TrainArgs,
}

#[test]
fn flags_override_file_which_overrides_preset() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("c.toml");
    std::fs::write(
        &path,
        "preset = \"paper\"\nseed = 4\n[sac]\ngamma = 0.9\ntau = 0.01\n",
    )
    .unwrap();
    let cli = Cli::parse_from([
        "x",
        "--config",
        path.to_str().unwrap(),
        "--tau",
        "0.02",
        "--lr",
        "5e-4",
    ]);
    let cfg = TrainConfig::resolve(&cli.args).unwrap();
    assert_eq!(cfg.preset, Preset::Paper);
    assert_eq!(cfg.sac.random_steps, 10_000, "from the paper preset");
    assert_eq!((cfg.seed, cfg.sac.gamma, cfg.sac.tau), (4, 0.9, 0.02));
    assert_eq!(cfg.sac.critic_lr, 5e-4);
    let again: TrainConfig = toml::from_str(&cfg.to_toml()).unwrap();
    assert_eq!(again, cfg);
}

#[test]
fn bad_settings_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("c.toml");
    std::fs::write(&path, "[sac]\ngama = 0.9\n").unwrap();
    let cli = Cli::parse_from(["x", "--config", path.to_str().unwrap()]);
    assert!(TrainConfig::resolve(&cli.args).is_err());
    let cli = Cli::parse_from(["x", "--env", "mars"]);
    assert!(
        TrainConfig::resolve(&cli.args)
            .unwrap_err()
            .to_string()
            .contains("unknown environment")
    );
    let cli = Cli::parse_from(["x", "--batch-size", "0"]);
    assert!(TrainConfig::resolve(&cli.args).is_err());
}
