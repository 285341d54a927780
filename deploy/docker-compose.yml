# A local cluster: one advisor, one learner, a pool of rollout workers.
#
#   deploy/build-image                     # the selftransfer:latest image
#   openssl rand -hex 16 > deploy/admin.token; openssl rand -hex 16 > deploy/actor.token
#   docker-compose -f deploy/docker-compose.yml up -d --scale actor=3
#   docker-compose -f deploy/docker-compose.yml exec learner selftransfer health --addr 127.0.0.1:50052
#   docker-compose -f deploy/docker-compose.yml down      # `up` again resumes from the checkpoint
#
# Settings: deploy/config/train.toml (mounted), and these variables (shell or deploy/.env):
# SELFTRANSFER_ENV (hopper), SELFTRANSFER_METHOD (st-pi), SELFTRANSFER_STEPS (100000),
# SELFTRANSFER_ADVISOR_EPISODES (100), SELFTRANSFER_CHECKPOINT_EVERY_STEPS (5000),
# SELFTRANSFER_ACTOR_ENVS (2), SELFTRANSFER_IMAGE (selftransfer:latest).
# The run folder (config, metrics, TensorBoard, checkpoints) lives in the `runs` volume.
x-service: &service
  image: ${SELFTRANSFER_IMAGE:-selftransfer:latest}
  restart: unless-stopped
  environment:
    RUST_LOG: ${RUST_LOG:-info}

services:
  advisor:
    <<: *service
    command:
      - advisor
      - --listen=0.0.0.0:50051
      - --env=${SELFTRANSFER_ENV:-hopper}
      - --admin-token-file=/run/secrets/admin_token
      - --metrics-listen=0.0.0.0:9090
    secrets: [admin_token]
    healthcheck:
      test: ["CMD", "selftransfer", "health", "--addr", "127.0.0.1:50051"]
      interval: 5s
      timeout: 4s
      retries: 12

  learner:
    <<: *service
    # A run folder that holds a run is resumed; an empty volume starts one.
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >-
        out=/data/runs/cluster;
        if [ -f $$out/config.toml ]; then set -- --resume; else set --; fi;
        exec selftransfer learner --listen 0.0.0.0:50052 --advisor-addr advisor:50051
        --admin-token-file /run/secrets/admin_token --actor-token-file /run/secrets/actor_token
        --out $$out "$$@"
        --config /config/train.toml --env ${SELFTRANSFER_ENV:-hopper}
        --method ${SELFTRANSFER_METHOD:-st-pi} --steps ${SELFTRANSFER_STEPS:-100000}
        --advisor-episodes ${SELFTRANSFER_ADVISOR_EPISODES:-100}
        --checkpoint-every-steps ${SELFTRANSFER_CHECKPOINT_EVERY_STEPS:-5000}
    volumes:
      - runs:/data/runs
      - ./config/train.toml:/config/train.toml:ro
    secrets: [admin_token, actor_token]
    depends_on:
      advisor:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "selftransfer", "health", "--addr", "127.0.0.1:50052"]
      interval: 5s
      timeout: 4s
      retries: 12

  actor:
    <<: *service
    command:
      - actor
      - --learner=learner:50052
      - --advisor=advisor:50051
      - --envs=${SELFTRANSFER_ACTOR_ENVS:-2}
      - --actor-token-file=/run/secrets/actor_token
    secrets: [actor_token]
    depends_on:
      learner:
        condition: service_healthy

volumes:
  runs:

secrets:
  # LoadAdvisor on the advisor (the learner pushes each frozen advisor with it).
  admin_token:
    file: ./admin.token
  # Register / SendTransitions / StreamWeights on the learner (the actors send it).
  actor_token:
    file: ./actor.token
