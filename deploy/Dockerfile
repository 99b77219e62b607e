# SAMALM image: one image for every role (router, llm, sim, robot, runner); the command picks it.
#
# Build context is deploy/ (small: no venv, no .git). Wheels come from the host:
#   deploy/build-wheels.sh            # -> deploy/.build/wheels (+ requirements.txt)
#   docker build -f deploy/Dockerfile -t samalm:latest deploy                      # official base
#   docker build --build-arg BASE=samalm-base:bookworm -t samalm:latest deploy     # no registry
# The install uses no package index, so the same file works offline on the local base image
# (deploy/build-base-image.sh) and on python:3.11-slim-bookworm where a registry exists.
ARG BASE=python:3.11-slim-bookworm

FROM ${BASE} AS install
# deploy/build-image.sh tags this stage (samalm-install:cache) so its layers stay a build
# cache, and removes untagged images of earlier builds by this label.
LABEL samalm.stage=install
# llama.cpp needs libgomp1 (OpenMP) and roles want an init (tini) as PID 1: the local base has
# both; the official slim image gets them from the Debian mirror (a normal package install).
RUN if ! ldconfig -p | grep -q 'libgomp.so.1' || ! command -v tini >/dev/null; then \
      apt-get update -q && \
      DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends libgomp1 tini && \
      rm -rf /var/lib/apt/lists/*; \
    fi
COPY .build/wheels /wheels
# --no-deps with an exact pin list: the image holds the host venv's tested set and nothing
# else (pyrvo's declared ir-sim/scipy chain is not needed at run time, see deploy/venv_lock.py).
# The dependencies (/opt/samalm) and the project (/opt/samalm-app, on sys.path through a .pth
# file) are separate trees, so that a code change rebuilds and copies only the small one.
RUN python3 -m venv /opt/samalm && \
    /opt/samalm/bin/pip install --disable-pip-version-check --no-cache-dir -q \
      --no-index --find-links /wheels --no-deps -r /wheels/requirements.txt && \
    echo /opt/samalm-app > "$(/opt/samalm/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/samalm-app.pth"
ENV PYTHONDONTWRITEBYTECODE=1
COPY .build/project /project
RUN /opt/samalm/bin/pip install --disable-pip-version-check --no-cache-dir -q \
      --no-index --no-deps --target /opt/samalm-app /project/samalm-*.whl
# Fail the build, not the first run, if something is missing.
RUN /opt/samalm/bin/python -c "import samalm.cli, zenoh, msgspec, httpx, httpx_aiohttp, numpy, pyrvo, llama_cpp" && \
    PATH=/opt/samalm-app/bin:$PATH samalm --help >/dev/null

FROM ${BASE}
LABEL samalm.stage=app
RUN if ! ldconfig -p | grep -q 'libgomp.so.1' || ! command -v tini >/dev/null; then \
      apt-get update -q && \
      DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends libgomp1 tini && \
      rm -rf /var/lib/apt/lists/*; \
    fi && \
    (getent group samalm >/dev/null || groupadd --system --gid 10001 samalm) && \
    (getent passwd samalm >/dev/null || useradd --system --uid 10001 --gid samalm \
       --home-dir /home/samalm --create-home --shell /usr/sbin/nologin samalm) && \
    mkdir -p /runs /etc/samalm && chown samalm:samalm /runs
# Dependencies first: this layer is reused as long as the wheels are the same.
COPY --from=install /opt/samalm /opt/samalm
COPY zenoh /etc/samalm/zenoh
# Service helpers for compose and per-robot containers (see deploy/docker/*): the episode
# loop, the runner, the LLM service switch and the health probes.
COPY docker /opt/samalm/share/deploy
RUN ln -s ../share/deploy/episodes.py /opt/samalm/bin/samalm-episodes && \
    ln -s ../share/deploy/runner.py /opt/samalm/bin/samalm-runner && \
    ln -s ../share/deploy/healthcheck.py /opt/samalm/bin/samalm-healthcheck && \
    ln -s ../share/deploy/llm-service.sh /opt/samalm/bin/samalm-llm-service && \
    ln -s ../../etc/samalm/zenoh/run_router.py /opt/samalm/bin/samalm-zenoh-router
# The project itself (a few hundred kB): the only layer a code change rebuilds.
COPY --from=install /opt/samalm-app /opt/samalm-app
ENV PATH=/opt/samalm-app/bin:/opt/samalm/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    MPLBACKEND=Agg \
    MPLCONFIGDIR=/tmp/matplotlib \
    HOME=/home/samalm
USER samalm
WORKDIR /runs
# Zenoh router (tcp, tls) and the LLM server's default port; documentation only.
EXPOSE 7447 7448 8080
# tini forwards SIGTERM/SIGINT to the role (Python as PID 1 ignores default-action signals)
# and reaps the llama.cpp server process that `samalm llm serve` starts.
ENTRYPOINT ["tini", "-g", "--", "samalm"]
CMD ["--help"]
