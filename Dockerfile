# One image for all three roles of a railcosim deployment (docker-compose.yml):
#   railcosim serve vehicle --bind tcp://*:5601 ... the vehicle/track solver server
#   railcosim serve soil --bind tcp://*:5602 ...    the FE soil solver server
#   railcosim run SCENARIO --vehicle ... --soil ... the master
# The entrypoint is the railcosim command line; the service's command picks the role.
# A server binds loopback by default; bound to every interface (as a container must,
# to be reached) it needs CURVE keys (--curve-secret-key, --curve-clients-dir) or
# --insecure for a network whose every host is trusted (docs/security.md).
#
# BASE: python:3.11-slim from a registry, or, on a host that reaches none, the same
# from Debian packages (scripts/build_base_image.sh, docs/deployment.md):
#   docker build -t railcosim:latest .
#   podman build --format docker --build-arg BASE=localhost/railcosim-base:bookworm \
#       -t railcosim:latest .
# (--format docker: the OCI image format has no HEALTHCHECK.)
ARG BASE=python:3.11-slim
FROM ${BASE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    # numba caches the compiled soil and vehicle kernels here; filled at build (below),
    # and writable by any uid (a host with another CPU compiles its own on first use).
    NUMBA_CACHE_DIR=/var/cache/railcosim/numba \
    # matplotlib's cache, for any uid (a uid without a home directory included).
    MPLCONFIGDIR=/tmp/matplotlib \
    # What the HEALTHCHECK greets: [NAME=]ENDPOINT and `railcosim wait` options (CURVE
    # keys); a server on another port sets its own (docker-compose.yml does).
    RAILCOSIM_HEALTHCHECK="server=tcp://127.0.0.1:5601"

WORKDIR /opt/railcosim
# The dependencies first, in a layer of their own that a change of the sources keeps:
# the requirements, with the plots (figures) and soil (PARDISO, snapshots) extras.
COPY pyproject.toml /tmp/
RUN python -c "import tomllib; p = tomllib.load(open('/tmp/pyproject.toml', 'rb'))['project']; \
x = p['optional-dependencies']; print('\n'.join(p['dependencies'] + x['plots'] + x['soil']))" \
        > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt /tmp/pyproject.toml \
    # pypardiso finds MKL's libmkl_rt (pip put it in /usr/local/lib) through the linker's
    # cache, or under sys.prefix, which is /usr, not /usr/local, with Debian's Python.
    && ldconfig
# The package, installed from a copy of the sources that goes away afterwards (see
# .dockerignore for what stays out: tests, results, .venv): a source tree in the working
# directory would shadow the installed package (its railcosim/ folder is not the
# package the wheel maps), and `railcosim run` spawns its servers with python -m. Kept
# in /opt/railcosim: the scenarios, and the master's entrypoint in docker-compose.yml.
COPY . /usr/src/railcosim/
RUN pip install --no-deps "/usr/src/railcosim[plots,soil]" \
    && mkdir scripts \
    && cp -r /usr/src/railcosim/scenarios . \
    && cp /usr/src/railcosim/scripts/as_results_owner.sh scripts/ \
    && rm -rf /usr/src/railcosim \
    && useradd --create-home --uid 1000 railcosim \
    && mkdir -p /results /keys \
    && chown railcosim /results \
    && chmod 755 scripts/as_results_owner.sh

# Warm-up: ten macro steps of the CI scenario in each configuration whose kernels differ
# (X-T, X-X, the HHT soil) compile every numba kernel, so that no container compiles
# them again at its start.
RUN sed 's/^t_end = .*/t_end = 0.01/' scenarios/ci.toml > /tmp/warm-up.toml \
    && for flags in "--coupling x-t" "--coupling x-x" "--soil-integrator hht"; do \
        railcosim run /tmp/warm-up.toml $flags --no-progress --overwrite \
            --out /tmp/warm-up.h5 >/dev/null 2>/tmp/warm-up.log \
        || { cat /tmp/warm-up.log; exit 1; }; \
    done \
    && rm -f /tmp/warm-up* \
    && chmod -R a+rwX "$NUMBA_CACHE_DIR"

USER railcosim
EXPOSE 5601 5602
VOLUME ["/results"]
# A server is healthy when it answers hello on its own port; the master's service
# turns the check off (docker-compose.yml).
HEALTHCHECK --interval=30s --timeout=20s --start-period=60s --retries=3 \
    CMD railcosim wait $RAILCOSIM_HEALTHCHECK --timeout 15 >/dev/null || exit 1
ENTRYPOINT ["railcosim"]
CMD ["--help"]
