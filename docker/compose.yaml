# Headless deployment on two hosts, one Zenoh router per host (docs/bus.md, "Multi-host").
#
# Once, on any machine (then copy both folders to every host; chown: the containers run as
# uid 10001 and the files are mode 0600):
#   pushpick bus certs --out docker/certs --host router-ops=ops.example --host router-cell=router-cell
#   pushpick bus credentials --out docker/secrets
#   chown -R 10001 docker/certs docker/secrets
#
#   ops host :  OPS_BIND=10.0.0.5 docker compose -f docker/compose.yaml --profile ops up -d
#   cell host:  OPS_ROUTER=tls/ops.example:7447 docker compose -f docker/compose.yaml --profile cell up -d
#
# Security (nothing here is optional or commented out):
# - every router accepts only the users of secrets/bus_users.txt and applies the access rules
#   of server/bus_security.py (deny by default, each role its own keys);
# - the only link between hosts is router to router over TLS with client certificates; the
#   ops router matches the cell router by its certificate's name and its `router` user;
# - published ports: the ops router's TLS port 7447 on OPS_BIND only (default 127.0.0.1: set it
#   to the address the cell hosts reach), the REST API on the ops host's loopback. Nothing of
#   the cell host is published: its processes reach their router on the compose network.
#
# Not tested here: the development machine has no Docker engine. The same configs (TLS, users,
# rules) are tested with Python routers on loopback (tests/test_bus_security.py).

x-image: &image
  build: { context: .., dockerfile: docker/Dockerfile }
  image: pushpick:0.1.0
  restart: unless-stopped
  environment: &env
    PYTHONUNBUFFERED: "1"

x-secrets: &secrets
  - "./secrets:/run/secrets/pushpick:ro"
  - "./zenoh/client.json5:/etc/zenoh/client.json5:ro"

services:
  # ---------------------------------------------------------------- ops host
  router-ops:
    <<: *image
    build: { context: .., dockerfile: docker/Dockerfile, target: router }
    profiles: [ops]
    command: ["pushpick", "router", "--zenoh-config", "/etc/zenoh/router.json5"]
    volumes:
      - "./zenoh/router-ops.json5:/etc/zenoh/router.json5:ro"
      - "./certs:/etc/zenoh/certs:ro"
      - "./secrets:/run/secrets/pushpick:ro"
    # TLS (mutual) for the cell hosts' routers; its plain-TCP port 7448 stays on the compose
    # network for this host's orchestrator.
    ports: ["${OPS_BIND:-127.0.0.1}:7447:7447"]

  orchestrator:
    <<: *image
    build: { context: .., dockerfile: docker/Dockerfile, target: orchestrator }
    profiles: [ops]
    depends_on: [router-ops]
    # `pushpick serve`: the orchestrator alone, a client of this host's router with the
    # orchestrator role's credentials. Bound to 0.0.0.0 inside the container only; the port is
    # published on the host's loopback (put a TLS proxy in front for remote operators).
    command: ["pushpick", "serve", "--host", "0.0.0.0", "--data-dir", "/home/pushpick/data",
              "--connect", "tcp/router-ops:7448"]
    environment:
      <<: *env
      PUSHPICK_BUS_USER: orchestrator
      PUSHPICK_BUS_PASSWORD_FILE: /run/secrets/pushpick/orchestrator.password
    volumes: ["pushpick-data:/home/pushpick/data", "./secrets:/run/secrets/pushpick:ro"]
    ports: ["127.0.0.1:8000:8000"]

  # ---------------------------------------------------------------- cell host
  router-cell:
    <<: *image
    build: { context: .., dockerfile: docker/Dockerfile, target: router }
    profiles: [cell]
    volumes:
      - "./zenoh/router-cell.json5:/etc/zenoh/router.json5:ro"
      - "./certs:/etc/zenoh/certs:ro"
      - "./secrets:/run/secrets/pushpick:ro"
    # Listens on the compose network only (no ports: published); links to the ops router over
    # TLS as the `router` user.
    command: ["pushpick", "router", "--zenoh-config", "/etc/zenoh/router.json5",
              "--connect", "${OPS_ROUTER:-tls/router-ops:7447}",
              "--user", "router", "--password-file", "/run/secrets/pushpick/router.password"]

  cell0:
    <<: *image
    build: { context: .., dockerfile: docker/Dockerfile, target: cell }
    profiles: [cell]
    depends_on: [router-cell]
    command: ["pushpick", "cell", "sim", "--cell", "cell0", "--clock", "realtime",
              "--connect", "tcp/router-cell:7447", "--zenoh-config", "/etc/zenoh/client.json5",
              "--user", "cell", "--password-file", "/run/secrets/pushpick/cell.password"]
    volumes: *secrets

  control0:
    <<: *image
    build: { context: .., dockerfile: docker/Dockerfile, target: control }
    profiles: [cell]
    depends_on: [router-cell]
    command: ["pushpick", "worker", "control", "--cell", "cell0",
              "--connect", "tcp/router-cell:7447", "--zenoh-config", "/etc/zenoh/client.json5",
              "--user", "control", "--password-file", "/run/secrets/pushpick/control.password"]
    volumes: *secrets

  perception0:
    <<: *image
    build: { context: .., dockerfile: docker/Dockerfile, target: perception }
    profiles: [cell]
    depends_on: [router-cell]
    command: ["pushpick", "worker", "perception", "--cell", "cell0",
              "--connect", "tcp/router-cell:7447", "--zenoh-config", "/etc/zenoh/client.json5",
              "--user", "perception", "--password-file", "/run/secrets/pushpick/perception.password"]
    volumes: *secrets

volumes:
  pushpick-data: {}
