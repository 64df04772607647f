# CloudEdge on one host with Docker: a zenoh router and every CloudEdge role as a service.
# Everything is a client of the router, so the netem proxy sits between edge and cloud.
# Two-machine deployment (cloud GPU host + robot): see docs/deployment.md.
#
#   docker compose up --build            # router, cloud, netem, recorder, edge (one episode)
#   NETEM_PROFILE=rtt1000 docker compose up
#
# Logs (MCAP, MP4, JSON summaries) land in the `logs` volume.
x-cloudedge: &cloudedge
  build: .
  image: cloudedge:latest
  env_file: deploy/cloudedge.env
  volumes:
    - logs:/logs
  depends_on:
    - router
  restart: "no"

services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["--config", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "7447:7447"

  cloud:
    <<: *cloudedge
    command: ["cloud", "--policy", "${POLICY:-cloudedge}", "--mode", "client",
              "--connect", "tcp/router:7447", "--stats-json", "/logs/cloud.json"]

  netem:
    <<: *cloudedge
    command: ["netem", "--profile", "${NETEM_PROFILE:-rtt0}", "--mode", "client",
              "--connect", "tcp/router:7447", "--stats-json", "/logs/netem.json"]

  recorder:
    <<: *cloudedge
    command: ["record", "--out", "/logs/run.mcap", "--mode", "client", "--connect", "tcp/router:7447"]

  edge:
    <<: *cloudedge
    command: ["edge", "--task", "${TASK:-pilot/bear_in_box_static}", "--policy", "${POLICY:-cloudedge}",
              "--episodes", "${EPISODES:-1}", "--log-dir", "/logs", "--json", "/logs/edge.json",
              "--mode", "client", "--connect", "tcp/router:7447"]
    depends_on:
      - router
      - cloud
      - netem

volumes:
  logs:
