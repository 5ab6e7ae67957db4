# The swarm in containers (docs/architecture.md, "Containers"): two meshed
# Zenoh routers (router, router-2), one plume server, and for each graph node
# one simulated vehicle and one agent. Every built-in scenario has 4 agents,
# hence vehicle1..4 and agent1..4; Compose gives replicas no index, so each
# service sets its own AGENT_ID.
#
#   docker compose build
#   SWARM_EPOCH=$(date +%s) docker compose up
#   SWARM_EPOCH=$(( $(date +%s) + 20 )) TIME_SCALE=2 SCENARIO=paper-consensus docker compose up
#   docker compose down -v
#
# Variables, from the shell or an .env file beside this file. Building, `config`,
# `down` and the like need none of them; SWARM_EPOCH matters only to running:
#   SWARM_EPOCH  required by `up`: UNIX seconds of sim t = 0. Every process must
#                run on one clock and Compose cannot compute "now", so there is
#                no default: a fixed one would put sim t near 1.7e9 s, and one
#                "now" per container would give each its own clock. Compose
#                passes it on (empty when unset) and the plume server, each
#                vehicle and each agent checks it in its container before it
#                starts: without it the command exits 2 with the one line
#                "SWARM_EPOCH: set SWARM_EPOCH to the UNIX time of sim t = 0, ..."
#                (then `up` reports the vehicles as failed dependencies of the
#                agents; the router keeps no clock and needs none). A few seconds
#                ahead lets the containers start first (agents arm and hold still
#                until t = 0); an epoch in the past makes them join late.
#   TIME_SCALE   sim seconds per wall second (default 1, real time). Faster
#                runs need the CPU for it: the loops run at the scenario's rates
#                in sim Hz (paper-consensus controls at 500 Hz), and a vehicle
#                whose setpoints stop for 1 sim s (COM_OF_LOSS_T) falls back to
#                AUTO.LOITER until its agent re-enters OFFBOARD (every 5 s).
#   SCENARIO     built-in name or a TOML path inside the image (default
#                plume-estimate, the best method); it must have 4 agents, as all
#                built-ins do.
#   ROUTER_PORT  the router's TCP port (default 7447, zenohd's); also published
#                on the host's 127.0.0.1 so tools there can connect to the swarm.
#   ROUTER2_PORT router-2's TCP port (default 7448), published the same way.
#   PORT_BASE    MAVLink port base (default 14540, PX4 SITL's): agent i binds
#                PORT_BASE+i-1, vehicle i listens on PORT_BASE+40+i-1.
#   FOXGLOVE_PORT  the recorder's live Foxglove WebSocket (default 8765, the
#                app's), published on the host's 127.0.0.1: open
#                ws://127.0.0.1:8765 in Foxglove while the swarm flies.
#   SWARM_IMAGE  the image's name (default odor-swarm:latest).
#
# The recorder service (`swarm view`) joins as the read-only viewer, serves the
# swarm live to Foxglove and records it: runs/compose-$SWARM_EPOCH/run.mcap, and
# when the scenario's time is up it writes the run directory from the recording
# (summary.json, time series, figures) and exits 0.
#
# Commands are `sh -c` strings so the service's environment (AGENT_ID, ...)
# expands inside the container; `$$` is Compose's escape for a literal `$`.
# `exec` replaces the shell with the swarm process, so stop signals reach it.
# Before it, `: "$${SWARM_EPOCH:?...}"` stops the shell with that message when
# SWARM_EPOCH is unset or empty (`\$$(date +%s)` prints as `$(date +%s)`).
#
# Trust (README "Trust and faults"): the one-shot `credentials` service makes a
# fresh swarm CA, one certificate per process, the router's access control from
# the scenario's graph and one MAVLink signing key per vehicle, into the `creds`
# volume (files mode 0600, owned by the image's user `swarm`, which every service
# runs as); every other service starts after it has exited 0 and mounts the volume
# read-only. So each `up` gets new credentials; a container restarted by its
# restart policy keeps the set it started with.
#
# Zenoh: every process is a client connecting explicitly to the routers over
# mutual TLS, presenting its own certificate (agent-N, plume-server; the router
# checks the name against its ACL); multicast scouting stays off, the package
# default. The two routers are a mesh (swarm.net.router): router-2 connects to
# router, each presents its own certificate (router, router-2) and enforces the
# same ACL, and every member is given both: it holds a link to the first that
# answers and turns to the other when that one dies (a gap of tens of ms), so the
# loss of either router stops no member. Their lease, 500 ms
# (swarm.net.netconfig.MESH_LEASE_MS), lets members drop a frozen router about
# as fast. MAVLink: every link is signed with its vehicle's key (from the
# key file, never argv); each vehicle keeps its signing timestamps in the
# `vehicle-state` volume, so a frame captured before a vehicle restart is a replay
# after it. Each agent sends to its vehicle by service name (host names are
# resolved once, when the process starts, hence depends_on) and, signed, hears
# only that address; the vehicle answers any peer that sends it validly signed
# MAVLink, so it needs no --target: its default one, 127.0.0.1 in its own
# container, reaches nobody. This way a restarted agent, whose container may get
# a new address, is found again by its vehicle.
#
# Tested in a real Docker engine, where one answers, by
# tests/integration/test_compose_docker.py (build, up, locate the source, stop,
# down), and without one by tests/integration/test_compose.py, which runs each
# service's command, with its environment, as a local process.

x-swarm-env: &swarm-env
  SWARM_EPOCH: ${SWARM_EPOCH:-}  # checked by the commands that need it (see the top)
  TIME_SCALE: ${TIME_SCALE:-1}
  SCENARIO: ${SCENARIO:-plume-estimate}
  ROUTER_PORT: ${ROUTER_PORT:-7447}
  ROUTER2_PORT: ${ROUTER2_PORT:-7448}
  PORT_BASE: ${PORT_BASE:-14540}
  FOXGLOVE_PORT: ${FOXGLOVE_PORT:-8765}
  # Where the `creds` volume is mounted; the processes read it as --credentials.
  SWARM_CREDENTIALS: /app/creds

# Every service runs the one image built from the Dockerfile here (SWARM_IMAGE
# names it; default odor-swarm:latest). Its base is the build argument
# BASE_IMAGE (default python:3.11-slim; without a registry, build one with
# tests/integration/docker_base.py and pass --build-arg BASE_IMAGE=odor-swarm-base:bookworm).
x-service: &service
  image: ${SWARM_IMAGE:-odor-swarm:latest}
  build: .
  # tini as PID 1 forwards signals and reaps; stop with SIGINT, the signal every
  # swarm process handles by holding, disarming and closing its sessions.
  init: true
  stop_signal: SIGINT
  stop_grace_period: 20s
  volumes:
    - runs:/app/runs
    - creds:/app/creds:ro

# Zenoh health: the process holds its liveliness token on the routers, asked
# from a short-lived client session over mutual TLS with the read-only `viewer`
# certificate (the ACL lets it query liveliness, and put nothing). Python's
# argument is the token's key (with {VAR} taken from the environment); the key
# layout is swarm.net.transport's, swarm prefix "swarm", and the TLS keys are
# swarm.net.zenoh_transport.tls_section's. It imports zenoh alone: importing the
# swarm package (pydantic, numpy) would cost a busy host ~1 s of CPU per check
# and per container.
x-zenoh-alive-code: &zenoh-alive-code |
  import json, os, sys, zenoh
  creds = os.environ["SWARM_CREDENTIALS"]
  conf = zenoh.Config()
  conf.insert_json5("mode", json.dumps("client"))
  conf.insert_json5("connect/endpoints", json.dumps(["tls/router:" + os.environ["ROUTER_PORT"],
                                                    "tls/router-2:" + os.environ["ROUTER2_PORT"]]))
  conf.insert_json5("scouting/multicast/enabled", "false")
  conf.insert_json5("transport/link/tls", json.dumps({
      "root_ca_certificate": creds + "/ca.pem", "enable_mtls": True,
      "connect_certificate": creds + "/viewer.pem", "connect_private_key": creds + "/viewer.key"}))
  with zenoh.open(conf) as session:
      replies = list(session.liveliness().get(sys.argv[1].format(**os.environ), timeout=2.0))
  sys.exit(0 if any(r.ok is not None for r in replies) else 1)

x-zenoh-health: &zenoh-health
  interval: 10s
  timeout: 5s
  retries: 3
  start_period: 30s

x-vehicle: &vehicle
  <<: *service
  command:
    - sh
    - -c
    - >-
      : "$${SWARM_EPOCH:?set SWARM_EPOCH to the UNIX time of sim t = 0, e.g. \$$(date +%s)}";
      exec swarm vehicle --id "$${AGENT_ID}" --scenario "$${SCENARIO}"
      --port-base "$${PORT_BASE}" --listen "0.0.0.0:$$((PORT_BASE + 40 + AGENT_ID - 1))"
      --epoch "$${SWARM_EPOCH}" --time-scale "$${TIME_SCALE}"
      --signing-key-file "$${SWARM_CREDENTIALS}/vehicle-$${AGENT_ID}.key.hex"
      --signing-state-file "/app/state/vehicle-$${AGENT_ID}.signing.json"
  volumes:
    - runs:/app/runs
    - creds:/app/creds:ro
    - vehicle-state:/app/state
  # Healthy once its MAVLink port is bound: it serves from then on. Read from
  # /proc rather than by sending MAVLink, which would make the check a peer that
  # the vehicle streams telemetry to for the next 10 s.
  healthcheck:
    test:
      - CMD
      - python
      - -c
      - |
        import os, sys
        port = int(os.environ["PORT_BASE"]) + 40 + int(os.environ["AGENT_ID"]) - 1
        rows = open("/proc/net/udp").read().splitlines()[1:]
        sys.exit(0 if any(int(r.split()[1].rsplit(":", 1)[1], 16) == port for r in rows) else 1)
    interval: 5s
    timeout: 5s
    retries: 3
    start_period: 20s
  # A restarted vehicle comes back disarmed at its start position while its
  # agent believes it is flying: restarting it would not heal the swarm.
  restart: "no"

x-agent: &agent
  <<: *service
  command:
    - sh
    - -c
    - >-
      : "$${SWARM_EPOCH:?set SWARM_EPOCH to the UNIX time of sim t = 0, e.g. \$$(date +%s)}";
      exec swarm agent --id "$${AGENT_ID}" --scenario "$${SCENARIO}"
      --mode client --connect "tls/router:$${ROUTER_PORT}" --connect "tls/router-2:$${ROUTER2_PORT}"
      --credentials "$${SWARM_CREDENTIALS}"
      --port-base "$${PORT_BASE}" --vehicle "vehicle$${AGENT_ID}:$$((PORT_BASE + 40 + AGENT_ID - 1))"
      --signing-key-file "$${SWARM_CREDENTIALS}/vehicle-$${AGENT_ID}.key.hex"
      --epoch "$${SWARM_EPOCH}" --time-scale "$${TIME_SCALE}"
  healthcheck:
    <<: *zenoh-health
    test: [CMD, python, -c, *zenoh-alive-code, "swarm/alive/agent/{AGENT_ID}"]
  # An agent exits 1 when a link fails (no vehicle heartbeat in time, the router
  # unreachable): a fresh start retries, and the shared epoch puts it back in step.
  restart: on-failure

x-credentials-made: &credentials-made
  credentials:
    condition: service_completed_successfully

x-routers-up: &routers-up
  router:
    condition: service_healthy
  router-2:
    condition: service_healthy

x-agent-depends: &agent-depends
  <<: [*credentials-made, *routers-up]
  plume:
    condition: service_started

services:
  # One-shot: exits 0 once the set is written (the others wait for that). Each
  # router's certificate names its service (`router`, `router-2`), localhost and
  # 127.0.0.1 (the published ports, for tools on the host).
  credentials:
    <<: *service
    environment:
      <<: *swarm-env
    command:
      - sh
      - -c
      - >-
        exec swarm credentials make --scenario "$${SCENARIO}" --out "$${SWARM_CREDENTIALS}"
        --routers 2 --router-host router --router-host localhost --router-host 127.0.0.1 --force
    volumes:
      - creds:/app/creds
    restart: "no"

  router:
    <<: *service
    environment:
      <<: *swarm-env
    command:
      - sh
      - -c
      - >-
        exec swarm router --credentials "$${SWARM_CREDENTIALS}" --listen "tls/0.0.0.0:$${ROUTER_PORT}"
        --lease-ms 500
    depends_on:
      <<: *credentials-made
    ports:
      - "127.0.0.1:${ROUTER_PORT:-7447}:${ROUTER_PORT:-7447}"
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - import os, socket; socket.create_connection(("127.0.0.1", int(os.environ["ROUTER_PORT"])), timeout=2).close()
      interval: 2s
      timeout: 3s
      retries: 5
      start_period: 20s
    restart: on-failure

  # The mesh's second router: it connects to the first (and retries for as long as
  # that one is down, and opens it again when it restarts itself).
  router-2:
    <<: *service
    environment:
      <<: *swarm-env
    command:
      - sh
      - -c
      - >-
        exec swarm router --credentials "$${SWARM_CREDENTIALS}" --identity router-2
        --listen "tls/0.0.0.0:$${ROUTER2_PORT}" --connect "tls/router:$${ROUTER_PORT}" --lease-ms 500
    depends_on:
      <<: *credentials-made
    ports:
      - "127.0.0.1:${ROUTER2_PORT:-7448}:${ROUTER2_PORT:-7448}"
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - import os, socket; socket.create_connection(("127.0.0.1", int(os.environ["ROUTER2_PORT"])), timeout=2).close()
      interval: 2s
      timeout: 3s
      retries: 5
      start_period: 20s
    restart: on-failure

  plume:
    <<: *service
    environment:
      <<: *swarm-env
    command:
      - sh
      - -c
      - >-
        : "$${SWARM_EPOCH:?set SWARM_EPOCH to the UNIX time of sim t = 0, e.g. \$$(date +%s)}";
        exec swarm plume-server --scenario "$${SCENARIO}"
        --mode client --connect "tls/router:$${ROUTER_PORT}" --connect "tls/router-2:$${ROUTER2_PORT}"
        --credentials "$${SWARM_CREDENTIALS}"
        --epoch "$${SWARM_EPOCH}" --time-scale "$${TIME_SCALE}"
    depends_on:
      <<: [*credentials-made, *routers-up]
    healthcheck:
      <<: *zenoh-health
      test: [CMD, python, -c, *zenoh-alive-code, "swarm/alive/plume"]
    # A restarted plume server rejoins on the shared epoch (it renews the plume).
    restart: on-failure

  recorder:
    <<: *service
    environment:
      <<: *swarm-env
    command:
      - sh
      - -c
      - >-
        : "$${SWARM_EPOCH:?set SWARM_EPOCH to the UNIX time of sim t = 0, e.g. \$$(date +%s)}";
        exec swarm view --connect "tls/router:$${ROUTER_PORT}" --connect "tls/router-2:$${ROUTER2_PORT}"
        --credentials "$${SWARM_CREDENTIALS}"
        --scenario "$${SCENARIO}" --epoch "$${SWARM_EPOCH}" --time-scale "$${TIME_SCALE}"
        --foxglove "0.0.0.0:$${FOXGLOVE_PORT}" --record "/app/runs/compose-$${SWARM_EPOCH}"
    ports:
      - "127.0.0.1:${FOXGLOVE_PORT:-8765}:${FOXGLOVE_PORT:-8765}"
    depends_on:
      <<: [*credentials-made, *routers-up]
    # Healthy once its Foxglove WebSocket listens.
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - import os, socket; socket.create_connection(("127.0.0.1", int(os.environ["FOXGLOVE_PORT"])), timeout=2).close()
      interval: 5s
      timeout: 3s
      retries: 3
      start_period: 30s
    # It exits 0 when the scenario's time is up, its run directory written.
    restart: "no"

  vehicle1:
    <<: *vehicle
    environment:
      <<: *swarm-env
      AGENT_ID: "1"
    depends_on:
      <<: *credentials-made

  vehicle2:
    <<: *vehicle
    environment:
      <<: *swarm-env
      AGENT_ID: "2"
    depends_on:
      <<: *credentials-made

  vehicle3:
    <<: *vehicle
    environment:
      <<: *swarm-env
      AGENT_ID: "3"
    depends_on:
      <<: *credentials-made

  vehicle4:
    <<: *vehicle
    environment:
      <<: *swarm-env
      AGENT_ID: "4"
    depends_on:
      <<: *credentials-made

  agent1:
    <<: *agent
    environment:
      <<: *swarm-env
      AGENT_ID: "1"
    depends_on:
      <<: *agent-depends
      vehicle1:
        condition: service_healthy

  agent2:
    <<: *agent
    environment:
      <<: *swarm-env
      AGENT_ID: "2"
    depends_on:
      <<: *agent-depends
      vehicle2:
        condition: service_healthy

  agent3:
    <<: *agent
    environment:
      <<: *swarm-env
      AGENT_ID: "3"
    depends_on:
      <<: *agent-depends
      vehicle3:
        condition: service_healthy

  agent4:
    <<: *agent
    environment:
      <<: *swarm-env
      AGENT_ID: "4"
    depends_on:
      <<: *agent-depends
      vehicle4:
        condition: service_healthy

volumes:
  # Run directories, kept across `down` unless `down -v`; for instance
  # `docker compose run --rm --no-deps router swarm simulate`
  # writes /app/runs/plume-consensus+-seed7 here.
  runs:
  # The swarm's credentials, written by the `credentials` service at each `up`.
  creds:
  # The vehicles' MAVLink signing timestamps (replay protection across restarts).
  vehicle-state:
