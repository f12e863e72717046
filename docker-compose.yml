# railcosim on one Docker host: the two solver servers and the master, one image.
#
#   docker-compose build                   # one image, tagged railcosim:latest
#   mkdir -p results && docker-compose up --exit-code-from master
#
# Overridable by environment variables (or an .env file beside this one):
#   VEHICLE_PORT (5601), SOIL_PORT (5602)   ports the servers bind and the master dials
#   SCENARIO (scenarios/quick.toml)         scenario file, relative to /opt/railcosim
#   RESULTS (quick.h5)                      results file name, in ./results on the host
#   RUN_FLAGS ()                            more `railcosim run` flags, e.g. --overwrite
#                                           (an existing RESULTS file is refused otherwise)
#   WAIT_TIMEOUT (300)                      seconds the master waits for both servers
#   RAILCOSIM_UID (1000)                    uid the master writes ./results as
#   HEARTBEAT_TIMEOUT (2.0)                 seconds of silence before a connection counts
#                                           as lost, on all three (raise on an overloaded host)
#
# Start order is not readiness: the master first runs `railcosim wait`, which
# blocks until both servers answer hello (or fails after WAIT_TIMEOUT s), then
# the run. Each server serves one session and exits, so `up` ends with the run.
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
# then swap each service's `command` for its CURVE line below and uncomment
# the matching `volumes` entry (keys are mounted read-only; secrets never
# leave the host's ./keys).
version: "3.7"

services:
  vehicle:
    build: .
    image: railcosim:latest
    command: ["serve", "vehicle", "--bind", "tcp://*:${VEHICLE_PORT:-5601}", "--insecure", "--exit-after-session", "--heartbeat-timeout", "${HEARTBEAT_TIMEOUT:-2.0}"]
    # CURVE command: ["serve", "vehicle", "--bind", "tcp://*:${VEHICLE_PORT:-5601}", "--exit-after-session", "--heartbeat-timeout", "${HEARTBEAT_TIMEOUT:-2.0}", "--curve-secret-key", "/keys/vehicle/vehicle.key_secret", "--curve-clients-dir", "/keys/clients"]
    # volumes: ["./keys:/keys:ro"]
    expose:
      - "${VEHICLE_PORT:-5601}"

  soil:
    build: .
    image: railcosim:latest
    command: ["serve", "soil", "--bind", "tcp://*:${SOIL_PORT:-5602}", "--insecure", "--exit-after-session", "--heartbeat-timeout", "${HEARTBEAT_TIMEOUT:-2.0}"]
    # CURVE command: ["serve", "soil", "--bind", "tcp://*:${SOIL_PORT:-5602}", "--exit-after-session", "--heartbeat-timeout", "${HEARTBEAT_TIMEOUT:-2.0}", "--curve-secret-key", "/keys/soil/soil.key_secret", "--curve-clients-dir", "/keys/clients"]
    # volumes: ["./keys:/keys:ro"]
    expose:
      - "${SOIL_PORT:-5602}"

  master:
    build: .
    image: railcosim:latest
    depends_on:
      - vehicle
      - soil
    user: "${RAILCOSIM_UID:-1000}"
    volumes:
      - ./results:/results
      # - ./keys:/keys:ro
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >-
        railcosim wait vehicle=tcp://vehicle:${VEHICLE_PORT:-5601} soil=tcp://soil:${SOIL_PORT:-5602}
        --timeout ${WAIT_TIMEOUT:-300}
        && exec railcosim run ${SCENARIO:-scenarios/quick.toml}
        --vehicle tcp://vehicle:${VEHICLE_PORT:-5601} --soil tcp://soil:${SOIL_PORT:-5602}
        --out /results/${RESULTS:-quick.h5} ${RUN_FLAGS:-}
        --heartbeat-timeout ${HEARTBEAT_TIMEOUT:-2.0}
    # CURVE command: ["railcosim wait vehicle=tcp://vehicle:${VEHICLE_PORT:-5601} soil=tcp://soil:${SOIL_PORT:-5602} --timeout ${WAIT_TIMEOUT:-300} --curve-secret-key /keys/master/master.key_secret --curve-server-key vehicle=/keys/vehicle/vehicle.key --curve-server-key soil=/keys/soil/soil.key && exec railcosim run ${SCENARIO:-scenarios/quick.toml} --vehicle tcp://vehicle:${VEHICLE_PORT:-5601} --soil tcp://soil:${SOIL_PORT:-5602} --out /results/${RESULTS:-quick.h5} ${RUN_FLAGS:-} --heartbeat-timeout ${HEARTBEAT_TIMEOUT:-2.0} --curve-secret-key /keys/master/master.key_secret --curve-server-key vehicle=/keys/vehicle/vehicle.key --curve-server-key soil=/keys/soil/soil.key"]
