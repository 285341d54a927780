apiVersion: v1
kind: ConfigMap
metadata:
  name: selftransfer-config
  labels: {app.kubernetes.io/part-of: selftransfer}
data:
  SELFTRANSFER_ENV: hopper
  SELFTRANSFER_METHOD: st-pi
  SELFTRANSFER_STEPS: "1000000"
  SELFTRANSFER_ADVISOR_EPISODES: "100"
  SELFTRANSFER_ACTOR_ENVS: "4"
  RUST_LOG: info
  # `selftransfer train --config` keys for the learner.
  train.toml: |
    preset = "sb3"
    checkpoint_every_steps = 10000
    keep_checkpoints = 3
