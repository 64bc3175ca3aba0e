# One learner and N actors on one Docker host, from the scratch images that
# deploy/build-images.sh builds (no registry is involved).
#
#   cp deploy/etmapg.env.example deploy/etmapg.env     # then put a random token in it
#   docker-compose -f deploy/compose.yaml up -d --scale actor=4
#
# Written for docker-compose 1.29 (file format 3.8). Actors set no container_name and publish
# no port, so `--scale actor=N` works. See deploy/README.md.
version: "3.8"

services:
  learner:
    image: ${ETMAPG_LEARNER_IMAGE:-etmapg-learner:local}
    # ETMAPG_MAX_CONCURRENT_RUNS: runs trained side by side (seeds of one experiment and runs of
    # several), each with its own actors; ETMAPG_MAX_SESSIONS_PER_RUN caps the actors of one run
    # (0: no cap; 1: every run is served by one actor, as when trained alone).
    command: ["--listen", "0.0.0.0:50051", "--data", "/data", "--metrics-listen", "0.0.0.0:9100",
              "--max-concurrent-runs", "${ETMAPG_MAX_CONCURRENT_RUNS:-1}",
              "--max-sessions-per-run", "${ETMAPG_MAX_SESSIONS_PER_RUN:-0}"]
    # ETMAPG_TOKEN: the learner refuses a non-loopback address without it.
    env_file: ${ETMAPG_ENV_FILE:-etmapg.env}
    volumes:
      - data:/data
    ports:
      # Loopback only: the host's own etmapg CLI reaches it; other machines do not. For actors
      # on other hosts set ETMAPG_BIND to this host's address on a trusted network.
      - "${ETMAPG_BIND:-127.0.0.1}:${ETMAPG_PORT:-50051}:50051"
      # Prometheus text on GET /metrics (read-only, no token), for a scraper on this host.
      - "127.0.0.1:${ETMAPG_METRICS_PORT:-9100}:9100"
    networks:
      - etmapg
    restart: unless-stopped
    # On SIGTERM the learner writes a checkpoint before it exits; give it the time.
    stop_grace_period: 60s
    healthcheck:
      # No shell in the image: the learner binary itself asks grpc.health.v1 (token from the env).
      test: ["CMD", "/learner", "--health", "http://127.0.0.1:50051"]
      interval: 5s
      timeout: 5s
      retries: 3
      start_period: 30s

  actor:
    image: ${ETMAPG_ACTOR_IMAGE:-etmapg-actor:local}
    command: ["--learner", "http://learner:50051", "--envs", "${ACTOR_ENVS:-4}"]
    env_file: ${ETMAPG_ENV_FILE:-etmapg.env}
    networks:
      - etmapg
    restart: unless-stopped
    stop_grace_period: 20s
    # Start order only: an actor that finds no learner retries with backoff on its own.
    depends_on:
      - learner

networks:
  # Compose names it <project>_etmapg (etmapg-smoke_etmapg in deploy/smoke.sh).
  etmapg: {}

volumes:
  # Experiments, metrics, checkpoints and summaries: <project>_data, kept across `down`
  # unless `down -v`.
  data: {}
