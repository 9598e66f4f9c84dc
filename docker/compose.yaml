# Headless deployment on two hosts, one Zenoh router per host (reference/platform_…md §5).
#
#   ops host :  docker compose -f docker/compose.yaml --profile ops  up -d
#   cell host:  OPS_ROUTER=tls/ops.example:7447 docker compose -f docker/compose.yaml --profile cell up -d
#
# Both profiles on one machine (`--profile ops --profile cell`) also work: the cell-host router
# then reaches the ops router over the compose network. Processes are peers of their own
# host's router only; routers link the hosts. Nothing in the project changes between the
# embedded `pushpick up` and this layout: only endpoints.
#
# Not tested here: the development machine has no Docker engine. The same topology is tested
# with two Python routers on loopback (tests/test_multihost.py).

x-image: &image
  build: { context: .., dockerfile: docker/Dockerfile }
  image: pushpick:0.1.0
  restart: unless-stopped
  environment:
    PYTHONUNBUFFERED: "1"

services:
  # ---------------------------------------------------------------- ops host
  router-ops:
    <<: *image
    build: { context: .., dockerfile: docker/Dockerfile, target: router }
    profiles: [ops]
    volumes: ["./zenoh/router-ops.json5:/etc/zenoh/router.json5:ro"]
    ports: ["7447:7447"]           # the cell hosts' routers connect here

  orchestrator:
    <<: *image
    build: { context: .., dockerfile: docker/Dockerfile, target: orchestrator }
    profiles: [ops]
    depends_on: [router-ops]
    # `pushpick serve`: the orchestrator alone, a peer of this host's router. Bound to 0.0.0.0
    # inside the container only; the port is published on the host's loopback (put a TLS proxy
    # in front for remote operators).
    command: ["pushpick", "serve", "--host", "0.0.0.0", "--data-dir", "/home/pushpick/data",
              "--connect", "tcp/router-ops:7447"]
    volumes: ["pushpick-data:/home/pushpick/data"]
    ports: ["127.0.0.1:8000:8000"]

  # ---------------------------------------------------------------- cell host
  router-cell:
    <<: *image
    build: { context: .., dockerfile: docker/Dockerfile, target: router }
    profiles: [cell]
    volumes: ["./zenoh/router-cell.json5:/etc/zenoh/router.json5:ro"]
    command: ["pushpick", "router", "--zenoh-config", "/etc/zenoh/router.json5",
              "--listen", "tcp/0.0.0.0:7447", "--connect", "${OPS_ROUTER:-tcp/router-ops:7447}"]

  cell0:
    <<: *image
    build: { context: .., dockerfile: docker/Dockerfile, target: cell }
    profiles: [cell]
    depends_on: [router-cell]
    command: ["pushpick", "cell", "sim", "--cell", "cell0", "--clock", "realtime",
              "--connect", "tcp/router-cell:7447", "--zenoh-config", "/etc/zenoh/peer.json5"]
    volumes: ["./zenoh/peer.json5:/etc/zenoh/peer.json5:ro"]

  control0:
    <<: *image
    build: { context: .., dockerfile: docker/Dockerfile, target: control }
    profiles: [cell]
    depends_on: [router-cell]
    command: ["pushpick", "worker", "control", "--cell", "cell0",
              "--connect", "tcp/router-cell:7447", "--zenoh-config", "/etc/zenoh/peer.json5"]
    volumes: ["./zenoh/peer.json5:/etc/zenoh/peer.json5:ro"]

  perception0:
    <<: *image
    build: { context: .., dockerfile: docker/Dockerfile, target: perception }
    profiles: [cell]
    depends_on: [router-cell]
    command: ["pushpick", "worker", "perception", "--cell", "cell0",
              "--connect", "tcp/router-cell:7447", "--zenoh-config", "/etc/zenoh/peer.json5"]
    volumes: ["./zenoh/peer.json5:/etc/zenoh/peer.json5:ro"]

volumes:
  pushpick-data: {}
