# One image for all three roles of a railcosim deployment (docker-compose.yml):
#   railcosim serve vehicle --bind tcp://*:5601 ... the vehicle/track solver server
#   railcosim serve soil --bind tcp://*:5602 ...    the FE soil solver server
#   railcosim run SCENARIO --vehicle ... --soil ... the master
# The entrypoint is the railcosim command line; the service's command picks the role.
# A server binds loopback by default; bound to every interface (as a container must,
# to be reached) it needs CURVE keys (--curve-secret-key, --curve-clients-dir) or
# --insecure for a network whose every host is trusted (docs/security.md).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    # numba compiles the soil kernels on first use; its cache must be writable by any uid.
    NUMBA_CACHE_DIR=/tmp/numba-cache

WORKDIR /opt/railcosim
# Everything the package needs (see .dockerignore for what stays out: tests, results, .venv).
COPY . .
RUN pip install . \
    && useradd --create-home --uid 1000 railcosim \
    && mkdir -p /results /keys \
    && chown railcosim /results

USER railcosim
EXPOSE 5601 5602
VOLUME ["/results"]
ENTRYPOINT ["railcosim"]
CMD ["--help"]
