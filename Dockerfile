# Image of the hsv-slpv service: plant, flight controller, ground station and the rerun viewer.
# Entry points: `hsv plant`, `hsv fc`, `hsv gs ...`, `rerun` (docker-compose.yml).
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    HSV_MAVLINK_CACHE=/app/.cache/mavlink \
    NUMBA_CACHE_DIR=/app/.cache/numba

WORKDIR /app
COPY pyproject.toml README.md ./
COPY interfaces ./interfaces
COPY plant_sim ./plant_sim
COPY design ./design
COPY flight_controller ./flight_controller
COPY ground_station ./ground_station
COPY hsv ./hsv

# install, switch rerun's analytics off, generate the MAVLink dialect once (mavgen at build
# time), compile the plant's numba kernels into the cache once (a cold compile costs ~5 s at
# every start otherwise), and synthesise the certified PDT gains the flight controller flies
RUN pip install . \
 && rerun analytics disable \
 && python -c "from interfaces.mavlink import load_dialect; load_dialect()" \
 && python -c "from design.trim import trim; from plant_sim.params import default_vehicle as d; from plant_sim.stepper import PlantStepper as P; p = d(); P(p, x0=trim(p, 9000.0, 87500.0).state.tolist()).advance(0.3, 0.2, 10)" \
 && hsv design synthesize --method pdt --out /app/artifacts/gains-pdt.json

EXPOSE 4560 5760 9090 9876
CMD ["hsv", "up", "--viewer", "web"]
