# A local warl cluster: one Zenoh router, the learner, the curriculum and N actors.
#
#   cd deploy && docker compose up --build -d --scale actor=2   # (v1 CLI: docker-compose ...)
#     builds warl:local from deploy/Dockerfile (the router service's `build:`; every role runs
#     that image). Without a registry: deploy/build-scratch-image.sh first, then `up` without
#     --build uses the prebuilt warl:local and pulls nothing.
#   docker compose up -d --scale actor=4 --no-recreate     # more actors mid-run
#   docker compose logs -f learner
#
# Settings (environment or a deploy/.env file):
#   WARL_IMAGE (warl:local)  WARL_RUN (default)  WARL_TASK (reach)  WARL_ROBOT (go2)
#   WARL_MODE (warl)  WARL_ENVS (64 robots per actor)  WARL_ITERATIONS (3000)
#   WARL_TRAIN_CONFIG (../configs/train/default.toml, mounted as /config/train.toml)
#   WARL_ROUTER_PUBLISH (7447:7447; the router's host port, for actors on other machines)
#
# Runs, checkpoints and metrics live in the named volume `runs` (/runs/<run>/ in the
# learner and curriculum). Learner and curriculum always start with --resume, so a restarted
# container continues from /runs/<run>/checkpoints/latest.json and curriculum.json.
version: "3.8"

x-warl: &warl
  image: ${WARL_IMAGE:-warl:local}
  restart: unless-stopped
  environment:
    RUST_LOG: ${RUST_LOG:-info,zenoh=warn,zenoh_transport=warn}
    NO_COLOR: "1"   # plain log lines in `docker logs`
  networks: [warl]
  # The learner writes a checkpoint on SIGTERM; give it time before SIGKILL.
  stop_grace_period: 60s
  logging:
    driver: json-file
    options: { max-size: "20m", max-file: "3" }

# The image has no shell, so health checks run the binary itself: `warl probe` finds the
# role's own liveliness token on the bus (learner and curriculum: id 0; an actor: an id of its
# container's hostname, `<hostname>-<pid>`), so "healthy" means this role's process is up and
# reaches the router.
x-probe: &probe
  interval: 30s
  timeout: 15s
  retries: 3
  start_period: 30s

services:
  router:
    <<: *warl
    # One build for all: the other roles run the image this one tags (WARL_IMAGE).
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    command: ["router", "--zenoh-config", "/zenoh/router.json5"]
    volumes:
      - ./zenoh:/zenoh:ro
    ports:
      - "${WARL_ROUTER_PUBLISH:-7447:7447}"
    stop_grace_period: 10s
    healthcheck:
      test: ["CMD", "/warl", "--version"]
      interval: 30s
      timeout: 5s
      retries: 3

  learner:
    <<: *warl
    depends_on: [router]
    command:
      - learner
      - --resume
      - --run=${WARL_RUN:-default}
      - --runs-dir=/runs
      - --task=${WARL_TASK:-reach}
      - --robot=${WARL_ROBOT:-go2}
      - --mode=${WARL_MODE:-warl}
      - --envs=${WARL_ENVS:-64}
      - --iterations=${WARL_ITERATIONS:-3000}
      - --config=/config/train.toml
      - --connect=tcp/router:7447
      - --zenoh-config=/zenoh/client.json5
    volumes:
      - runs:/runs
      - ./zenoh:/zenoh:ro
      - ${WARL_TRAIN_CONFIG:-../configs/train/default.toml}:/config/train.toml:ro
    healthcheck:
      <<: *probe
      test: ["CMD", "/warl", "probe", "--run", "${WARL_RUN:-default}", "--role", "learner", "--id", "0", "--connect", "tcp/router:7447"]
    # A learner that finished its iterations exits 0 and stays down; a crash restarts it.
    restart: on-failure

  curriculum:
    <<: *warl
    depends_on: [router]
    command:
      - curriculum
      - --resume
      - --run=${WARL_RUN:-default}
      - --runs-dir=/runs
      - --task=${WARL_TASK:-reach}
      - --robot=${WARL_ROBOT:-go2}
      - --mode=${WARL_MODE:-warl}
      - --envs=${WARL_ENVS:-64}
      - --iterations=${WARL_ITERATIONS:-3000}
      - --config=/config/train.toml
      - --connect=tcp/router:7447
      - --zenoh-config=/zenoh/client.json5
    volumes:
      - runs:/runs
      - ./zenoh:/zenoh:ro
      - ${WARL_TRAIN_CONFIG:-../configs/train/default.toml}:/config/train.toml:ro
    healthcheck:
      <<: *probe
      test: ["CMD", "/warl", "probe", "--run", "${WARL_RUN:-default}", "--role", "curriculum", "--id", "0", "--connect", "tcp/router:7447"]

  # Scale with `--scale actor=N`: no container_name, and the actor id defaults to
  # <container hostname>-<pid>, unique per container.
  actor:
    <<: *warl
    depends_on: [router]
    command:
      - actor
      - --run=${WARL_RUN:-default}
      - --runs-dir=/runs
      - --task=${WARL_TASK:-reach}
      - --robot=${WARL_ROBOT:-go2}
      - --mode=${WARL_MODE:-warl}
      - --envs=${WARL_ENVS:-64}
      - --config=/config/train.toml
      - --connect=tcp/router:7447
      - --zenoh-config=/zenoh/client.json5
    volumes:
      - ./zenoh:/zenoh:ro
      - ${WARL_TRAIN_CONFIG:-../configs/train/default.toml}:/config/train.toml:ro
    stop_grace_period: 20s
    healthcheck:
      <<: *probe
      test: ["CMD", "/warl", "probe", "--run", "${WARL_RUN:-default}", "--role", "actor", "--this-host", "--connect", "tcp/router:7447"]

networks:
  warl: {}

volumes:
  runs: {}
