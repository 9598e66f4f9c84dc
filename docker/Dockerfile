# One image, three roles (orchestrator, workers, sim cell): the role is the command.
# Not built on the development machine (no Docker engine there); see docs/bus.md.
#
#   docker build -f docker/Dockerfile -t pushpick:0.1.0 .
#   docker run --rm pushpick:0.1.0 pushpick --help
FROM python:3.11-slim-bookworm AS base

# Open3D's CPU runtime (libgomp1, libgl1) and its pybind module's libusb dependency.
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      libgomp1 libgl1 libusb-1.0-0 \
 && rm -rf /var/lib/apt/lists/*

RUN useradd --create-home --uid 10001 pushpick
WORKDIR /opt/pushpick

# Dependencies first (pinned in pyproject.toml) so code changes do not reinstall them.
COPY pyproject.toml README.md ./
COPY server/__init__.py server/__init__.py
COPY control_worker/__init__.py control_worker/__init__.py
COPY perception_worker/__init__.py perception_worker/__init__.py
COPY sim/__init__.py sim/__init__.py
COPY web/__init__.py web/__init__.py
RUN pip install --no-cache-dir .

COPY server server
COPY control_worker control_worker
COPY perception_worker perception_worker
COPY sim sim
COPY web web
RUN pip install --no-cache-dir --no-deps .

USER pushpick
ENV PYTHONUNBUFFERED=1
# Every process logs JSON lines on stderr (text under `docker run -t` unless --log-format json);
# the orchestrator keeps its data here.
VOLUME ["/home/pushpick/data"]
CMD ["pushpick", "--help"]

# Role-specific targets: `docker build --target cell …` etc. (same layers, different command).
# The CMDs below are for an open bus; docker/compose.yaml runs each with its role's credentials
# (--user/--password-file or PUSHPICK_BUS_USER/PUSHPICK_BUS_PASSWORD_FILE) against routers that
# refuse anyone else (docs/bus.md, Security).
FROM base AS orchestrator
EXPOSE 8000
# The orchestrator alone (REST API, job store, recorder), joining the host's router; the data
# directory (job store, API key, recordings) is the volume above.
CMD ["pushpick", "serve", "--host", "0.0.0.0", "--data-dir", "/home/pushpick/data", "--connect", "tcp/router:7447"]

FROM base AS control
CMD ["pushpick", "worker", "control", "--cell", "cell0", "--connect", "tcp/router:7447"]

FROM base AS perception
CMD ["pushpick", "worker", "perception", "--cell", "cell0", "--connect", "tcp/router:7447"]

FROM base AS cell
CMD ["pushpick", "cell", "sim", "--cell", "cell0", "--clock", "realtime", "--connect", "tcp/router:7447"]

FROM base AS router
EXPOSE 7447
CMD ["pushpick", "router", "--zenoh-config", "/etc/zenoh/router.json5"]
