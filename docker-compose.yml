# `docker compose up` runs the paper's formation scenario (section VII, scenario 1) as a
# distributed team: the official zenoh router image, and one container per process, each
# running the same `sdpteam` console script as a zenoh client of the router.
# The run directory (epochs.jsonl, summary.json, figures) lands in ./runs/compose.
# The tests check that this file parses and that every command is a real sdpteam command.
name: sdpteam

x-sdpteam: &sdpteam
  build: .
  image: sdpteam:latest
  depends_on: [router]
  restart: "no"

services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports: ["7447:7447"]

  world:
    <<: *sdpteam
    command: ["sdpteam", "world", "scenarios/paper_formation.toml", "--connect", "tcp/router:7447", "--out", "/runs/compose"]
    volumes: ["./runs:/runs"]

  coordinator:
    <<: *sdpteam
    command: ["sdpteam", "coordinator", "scenarios/paper_formation.toml", "--connect", "tcp/router:7447"]

  agent-r0:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r0", "--connect", "tcp/router:7447"]

  agent-r1:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r1", "--connect", "tcp/router:7447"]

  agent-r2:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r2", "--connect", "tcp/router:7447"]

  agent-r3:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r3", "--connect", "tcp/router:7447"]

  agent-r4:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r4", "--connect", "tcp/router:7447"]

  agent-r5:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r5", "--connect", "tcp/router:7447"]

  agent-r6:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r6", "--connect", "tcp/router:7447"]

  agent-r7:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r7", "--connect", "tcp/router:7447"]

  agent-r8:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r8", "--connect", "tcp/router:7447"]

  agent-r9:
    <<: *sdpteam
    command: ["sdpteam", "agent", "scenarios/paper_formation.toml", "--id", "r9", "--connect", "tcp/router:7447"]
