# `docker compose up` runs the paper's formation scenario (section VII, scenario 1) as a
# distributed team: the official zenoh router image, and one container per process, each
# running the same `sdpteam` console script as a zenoh client of the router.
# Secure by default: the `secrets` service writes fresh credentials for every process and the
# router's access-control list into the `secrets` volume (never into the repository), anew
# on every `up`; the router admits only those credentials and lets each role publish only
# its own keys (README, "Security"). Each process reads its own file there.
# The run directory (epochs.jsonl, summary.json, figures) lands in ./runs/compose.
# The tests check that this file parses and that every command is a real sdpteam command.
name: sdpteam

x-sdpteam: &sdpteam
  build: .
  image: sdpteam:latest
  depends_on:
    secrets: {condition: service_completed_successfully}
    router: {condition: service_started}
  restart: "no"

services:
  secrets:
    build: .
    image: sdpteam:latest
    command: ["sdpteam", "secrets", "scenarios/paper_formation.toml", "--out", "/secrets/team", "--replace",
              "--connect", "tcp/router:7447", "--listen", "tcp/0.0.0.0:7447"]
    volumes: ["secrets:/secrets"]
    restart: "no"

  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/secrets/team/router.json5"]
    depends_on:
      secrets: {condition: service_completed_successfully}
    volumes: ["secrets:/secrets:ro"]
    ports: ["7447:7447"]

  world:
    <<: *sdpteam
    command: ["sdpteam", "world", "scenarios/paper_formation.toml", "--connect", "tcp/router:7447",
              "--config", "/secrets/team/world.json5", "--out", "/runs/compose"]
    volumes: ["./runs:/runs", "secrets:/secrets:ro"]

  coordinator:
    <<: *sdpteam
    command: ["sdpteam", "coordinator", "scenarios/paper_formation.toml", "--connect", "tcp/router:7447",
              "--config", "/secrets/team/coordinator.json5"]
    volumes: ["secrets:/secrets:ro"]

  # takes over with a newer term if the coordinator goes (README, "Coordinator failover")
  standby:
    <<: *sdpteam
    command: ["sdpteam", "coordinator", "scenarios/paper_formation.toml", "--standby", "--connect",
              "tcp/router:7447", "--config", "/secrets/team/standby.json5"]
    volumes: ["secrets:/secrets:ro"]

  agent-r0:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r0", "--connect", "tcp/router:7447",
              "--config", "/secrets/team/agent-r0.json5"]
    volumes: ["secrets:/secrets:ro"]

  agent-r1:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r1", "--connect", "tcp/router:7447",
              "--config", "/secrets/team/agent-r1.json5"]
    volumes: ["secrets:/secrets:ro"]

  agent-r2:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r2", "--connect", "tcp/router:7447",
              "--config", "/secrets/team/agent-r2.json5"]
    volumes: ["secrets:/secrets:ro"]

  agent-r3:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r3", "--connect", "tcp/router:7447",
              "--config", "/secrets/team/agent-r3.json5"]
    volumes: ["secrets:/secrets:ro"]

  agent-r4:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r4", "--connect", "tcp/router:7447",
              "--config", "/secrets/team/agent-r4.json5"]
    volumes: ["secrets:/secrets:ro"]

  agent-r5:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r5", "--connect", "tcp/router:7447",
              "--config", "/secrets/team/agent-r5.json5"]
    volumes: ["secrets:/secrets:ro"]

  agent-r6:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r6", "--connect", "tcp/router:7447",
              "--config", "/secrets/team/agent-r6.json5"]
    volumes: ["secrets:/secrets:ro"]

  agent-r7:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r7", "--connect", "tcp/router:7447",
              "--config", "/secrets/team/agent-r7.json5"]
    volumes: ["secrets:/secrets:ro"]

  agent-r8:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r8", "--connect", "tcp/router:7447",
              "--config", "/secrets/team/agent-r8.json5"]
    volumes: ["secrets:/secrets:ro"]

  agent-r9:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r9", "--connect", "tcp/router:7447",
              "--config", "/secrets/team/agent-r9.json5"]
    volumes: ["secrets:/secrets:ro"]

volumes:
  secrets: {}
