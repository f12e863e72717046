# railcosim on one Docker host: the two solver servers and the master, one image.
#
#   docker-compose build                   # one image, tagged railcosim:latest (IMAGE)
#   docker-compose up --exit-code-from master
#
# Overridable by environment variables (or an .env file beside this one):
#   VEHICLE_PORT (5601), SOIL_PORT (5602)   ports the servers bind and the master dials
#   SCENARIO (scenarios/quick.toml)         scenario file, relative to /opt/railcosim
#   RESULTS (quick.h5)                      results file name, in RESULTS_DIR on the host
#   RESULTS_DIR (./results)                 host directory the master writes results in
#   RUN_FLAGS ()                            more `railcosim run` flags, e.g. --overwrite
#                                           (an existing RESULTS file is refused otherwise)
#   WAIT_TIMEOUT (300)                      seconds the master waits for both servers
#   RAILCOSIM_UID (1000)                    uid (and gid) the master writes ./results as
#   HEARTBEAT_TIMEOUT (2.0)                 seconds of silence before a connection counts
#                                           as lost, on all three (raise on an overloaded host)
#   BASE_IMAGE (python:3.11-slim)           the image's base; without a registry, the one
#                                           scripts/build_base_image.sh makes from Debian
#                                           packages: localhost/railcosim-base:bookworm
#   IMAGE (railcosim:latest)                the image's tag
#
# Start order is not readiness: the master first runs `railcosim wait`, which
# blocks until both servers answer hello (or fails after WAIT_TIMEOUT s), then
# the run. The servers' HEALTHCHECK greets their own port the same way.
#
# Who ends the run: the master, alone. The servers serve until they are stopped
# (no --exit-after-session), and `--exit-code-from master` (which implies
# --abort-on-container-exit) stops them, with SIGTERM, once the master has exited:
# after its summary, with its exit status as `up`'s. A server that left by itself
# at the end of its session would race the master's last lines (compose stops
# every container when the first one exits, and took the master down before its
# summary); one that left when the master's connection closed would still race
# the master container's exit, whose status `up` reports; and one the master
# stopped over the network would need --allow-remote-shutdown, which lets anyone
# who reaches the port stop it between sessions. A plain `up` (no
# --exit-code-from) leaves the servers waiting for the next master;
# `docker-compose down` ends them.
#
# ./results: the master starts as root only to give a ./results that the engine
# has just created (root's and empty: it did not exist) to RAILCOSIM_UID, then
# runs as that uid (scripts/as_results_owner.sh); a ./results that uid cannot
# write is refused, naming it, before anything runs.
#
# Listening: inside its container a server must bind every interface
# (tcp://*:PORT) for the master's container to reach it. `serve` refuses such a
# bind without CURVE unless `--insecure` says that every host that can reach
# the port is trusted (docs/security.md). The plain commands pass it: the ports
# are only `expose`d, on this project's own compose network, never published
# on the host. Publishing them (`ports:`), or any network shared with hosts you
# do not trust, calls for the CURVE commands, which need no --insecure.
#
# CurveZMQ (README "Security"): generate the keys once into ./keys,
#   railcosim keys generate vehicle --dir keys/vehicle
#   railcosim keys generate soil --dir keys/soil
#   railcosim keys generate master --dir keys/master
#   mkdir -p keys/clients && cp keys/master/master.key keys/clients/
# then swap each service's `command` and RAILCOSIM_HEALTHCHECK for their CURVE
# lines below and uncomment the matching `volumes` entry (keys are mounted
# read-only; secrets never leave the host's ./keys). A server's health check
# greets it with the master's key, the one its clients directory admits.

x-build: &build  # one image for the three services
  context: .
  args:
    BASE: "${BASE_IMAGE:-python:3.11-slim}"

services:
  vehicle:
    build: *build
    image: "${IMAGE:-railcosim:latest}"
    command: ["serve", "vehicle", "--bind", "tcp://*:${VEHICLE_PORT:-5601}", "--insecure", "--heartbeat-timeout", "${HEARTBEAT_TIMEOUT:-2.0}"]
    # CURVE command: ["serve", "vehicle", "--bind", "tcp://*:${VEHICLE_PORT:-5601}", "--heartbeat-timeout", "${HEARTBEAT_TIMEOUT:-2.0}", "--curve-secret-key", "/keys/vehicle/vehicle.key_secret", "--curve-clients-dir", "/keys/clients"]
    # volumes: ["./keys:/keys:ro"]
    environment:
      RAILCOSIM_HEALTHCHECK: "vehicle=tcp://127.0.0.1:${VEHICLE_PORT:-5601}"
      # CURVE RAILCOSIM_HEALTHCHECK: "vehicle=tcp://127.0.0.1:${VEHICLE_PORT:-5601} --curve-secret-key /keys/master/master.key_secret --curve-server-key /keys/vehicle/vehicle.key"
    expose:
      - "${VEHICLE_PORT:-5601}"

  soil:
    build: *build
    image: "${IMAGE:-railcosim:latest}"
    command: ["serve", "soil", "--bind", "tcp://*:${SOIL_PORT:-5602}", "--insecure", "--heartbeat-timeout", "${HEARTBEAT_TIMEOUT:-2.0}"]
    # CURVE command: ["serve", "soil", "--bind", "tcp://*:${SOIL_PORT:-5602}", "--heartbeat-timeout", "${HEARTBEAT_TIMEOUT:-2.0}", "--curve-secret-key", "/keys/soil/soil.key_secret", "--curve-clients-dir", "/keys/clients"]
    # volumes: ["./keys:/keys:ro"]
    environment:
      RAILCOSIM_HEALTHCHECK: "soil=tcp://127.0.0.1:${SOIL_PORT:-5602}"
      # CURVE RAILCOSIM_HEALTHCHECK: "soil=tcp://127.0.0.1:${SOIL_PORT:-5602} --curve-secret-key /keys/master/master.key_secret --curve-server-key /keys/soil/soil.key"
    expose:
      - "${SOIL_PORT:-5602}"

  master:
    build: *build
    image: "${IMAGE:-railcosim:latest}"
    depends_on:
      - vehicle
      - soil
    user: "0"  # only until /results is ready: scripts/as_results_owner.sh drops to RAILCOSIM_UID
    volumes:
      - "${RESULTS_DIR:-./results}:/results"
      # - ./keys:/keys:ro
    healthcheck:
      disable: true  # the image's check greets a server's port; the master has none
    entrypoint: ["/opt/railcosim/scripts/as_results_owner.sh", "${RAILCOSIM_UID:-1000}", "/bin/sh", "-c"]
    command:
      - >-
        railcosim wait vehicle=tcp://vehicle:${VEHICLE_PORT:-5601} soil=tcp://soil:${SOIL_PORT:-5602}
        --timeout ${WAIT_TIMEOUT:-300}
        && exec railcosim run ${SCENARIO:-scenarios/quick.toml}
        --vehicle tcp://vehicle:${VEHICLE_PORT:-5601} --soil tcp://soil:${SOIL_PORT:-5602}
        --out /results/${RESULTS:-quick.h5} ${RUN_FLAGS:-}
        --heartbeat-timeout ${HEARTBEAT_TIMEOUT:-2.0}
    # CURVE command: ["railcosim wait vehicle=tcp://vehicle:${VEHICLE_PORT:-5601} soil=tcp://soil:${SOIL_PORT:-5602} --timeout ${WAIT_TIMEOUT:-300} --curve-secret-key /keys/master/master.key_secret --curve-server-key vehicle=/keys/vehicle/vehicle.key --curve-server-key soil=/keys/soil/soil.key && exec railcosim run ${SCENARIO:-scenarios/quick.toml} --vehicle tcp://vehicle:${VEHICLE_PORT:-5601} --soil tcp://soil:${SOIL_PORT:-5602} --out /results/${RESULTS:-quick.h5} ${RUN_FLAGS:-} --heartbeat-timeout ${HEARTBEAT_TIMEOUT:-2.0} --curve-secret-key /keys/master/master.key_secret --curve-server-key vehicle=/keys/vehicle/vehicle.key --curve-server-key soil=/keys/soil/soil.key"]
