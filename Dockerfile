# Image of the hsv-slpv service: plant, flight controller (Python, or the C flight software with
# HSV_FC_IMPL=c), ground station, the zenoh router (`hsv router`) and the rerun viewer. Entry points:
# docker-compose.yml.
#
#   docker build -t hsv-slpv .                                   # from PyPI, on python:3.11-slim
#   docker build --build-arg BASE_IMAGE=hsv-base:bookworm -t hsv-slpv .   # any Debian-like image with python3 and venv
#
# Offline builds (no package index reachable from the build): put wheels of the project's
# dependencies in ./wheels first (scripts/compose-check does:
# `pip wheel -w wheels .` and `pip download -d wheels "setuptools>=68" wheel`); the install then
# uses them and nothing else. ./wheels is empty (absent) by default: the build uses PyPI.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    HSV_MAVLINK_CACHE=/app/.cache/mavlink \
    NUMBA_CACHE_DIR=/app/.cache/numba \
    PATH=/opt/venv/bin:$PATH

WORKDIR /app
# gcc and make (Debian's) for the C flight software (flight_controller/fsw, `hsv fc --impl c`, HSV_FC_IMPL=c),
# built at image build time below; skipped when the base image has them already
RUN if ! command -v gcc >/dev/null 2>&1 || ! command -v make >/dev/null 2>&1; then \
        apt-get update \
     && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends gcc make libc6-dev \
     && rm -rf /var/lib/apt/lists/* ; \
    fi
COPY pyproject.toml README.md ./
COPY interfaces ./interfaces
COPY plant_sim ./plant_sim
COPY design ./design
COPY flight_controller ./flight_controller
COPY ground_station ./ground_station
COPY hsv ./hsv
# the wheelhouse: wheels/* when the folder exists (README.md is there so that the COPY always has a source)
COPY README.md wheel[s] /wheels/

# the project in a venv (Debian's python refuses a system-wide pip install), from the wheelhouse
# when it has wheels, editable (the C build and `hsv fc --impl c` find flight_controller/fsw and
# build/fsw under /app); switch rerun's analytics off, generate the MAVLink dialect once (mavgen at
# build time), compile the plant's numba kernels into the cache once (a cold compile costs ~5 s
# at every start otherwise), build the C flight software (build/fsw/hsv-fc) and synthesise the
# certified PDT gains the flight controller flies
RUN python3 -m venv /opt/venv \
 && if ls /wheels/*.whl >/dev/null 2>&1; then \
        pip install --no-index --find-links /wheels -e . ; \
    else \
        pip install -e . ; \
    fi \
 && rm -rf /wheels \
 && rerun analytics disable \
 && python -c "from interfaces.mavlink import load_dialect; load_dialect()" \
 && python -c "from design.trim import trim; from plant_sim.params import default_vehicle as d; from plant_sim.stepper import PlantStepper as P; p = d(); P(p, x0=trim(p, 9000.0, 87500.0).state.tolist()).advance(0.3, 0.2, 10)" \
 && hsv fsw build \
 && hsv design synthesize --method pdt --out /app/artifacts/gains-pdt.json

EXPOSE 4560 5760 7447 9090 9876
CMD ["hsv", "up", "--viewer", "web"]
