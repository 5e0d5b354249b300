# skylight deployment: a Zenoh router (the official image), the onboard scheduler, the rover
# simulator and a ground recorder that saves a Rerun .rrd (and a message log) to a volume.
#
# Every link is mutual TLS against one CA and the router enforces who may say what
# (docs/architecture.md), deny by default. Make development certificates (and the router's
# zenohd.json5) first:
#
#   skylight certs --out certs      # or a site's own CA: see docs/operations.md
#   chown -R 1000 certs             # the services run as uid 1000 and keys are mode 600
#   docker compose up -d            # start; `docker compose logs -f` to watch
#   docker compose down             # stop (the recorder finalises the .rrd on SIGTERM)
#
# Configure by environment (or an .env file next to this one):
#   SKYLIGHT_SCENARIO       scenario file inside the image (default /app/scenarios/tiny.toml)
#   SKYLIGHT_ROVER          rover id (default r1)
#   SKYLIGHT_MISSION_RATE   simulated mission seconds per wall second (default 1000)
#   ZENOH_VERSION           eclipse/zenoh image tag (default 1.10.2, matches eclipse-zenoh)
#   SKYLIGHT_CERTS          folder of `skylight certs` (default ./certs); each service mounts
#                           its own identity's subfolder at /certs (router: certs/router)
#   ZENOH_LISTEN            router listen endpoints, JSON5 list (default ["tls/0.0.0.0:7447"])
#   ZENOH_CONNECT           routers to connect to across hosts, JSON5 list (default [])
#   ZENOH_ROUTER_ENDPOINT   where the services reach the router (default tls/router:7447)
#   ZENOH_PORT              host port published for the router (default 7447)
#
# Campaigns (profile `campaign`, off by default): a Ray head and workers from the same image,
# so every worker runs the very skylight the driver does. See docs/operations.md:
#
#   docker compose --profile campaign up -d --scale ray-worker=3
#   docker compose --profile campaign exec ray-head skylight campaign \
#       /app/scenarios/campaigns/depth_sensitivity.toml --engine ray --address auto \
#       --out /campaigns/depth
#
#   RAY_HEAD_CPUS           CPUs the head offers to runs (default 2; 0 = coordinate only)
#   RAY_WORKER_CPUS         CPUs each worker offers (default 2)
#   RAY_PORT                host port of the head's GCS (default 6379), for workers on other hosts
#   RAY_CLIENT_PORT         host port of the Ray client server (default 10001): a driver
#                           elsewhere uses --address ray://HOST:10001 (same Python and Ray)

x-skylight: &skylight
  build: .
  image: skylight:latest
  restart: unless-stopped
  stop_signal: SIGINT
  stop_grace_period: 30s
  environment:
    PYTHONUNBUFFERED: "1"
  # each service mounts only its own identity's folder of `skylight certs` at /certs: the CA
  # certificate and its own certificate and key; ca.key (in certs/ca/) is never mounted

services:
  router:
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    restart: unless-stopped
    command:
      - '--config=/certs/zenohd.json5'        # mutual TLS and the access rules
      - '--cfg=listen/endpoints:${ZENOH_LISTEN:-["tls/0.0.0.0:7447"]}'
      - '--cfg=connect/endpoints:${ZENOH_CONNECT:-[]}'
      - '--cfg=scouting/multicast/enabled:false'
      - '--rest-http-port=127.0.0.1:8000'     # health check only: not reachable from outside
    volumes:
      - ${SKYLIGHT_CERTS:-./certs}/router:/certs:ro
    ports:
      - "${ZENOH_PORT:-7447}:7447"
    healthcheck:
      # the REST plugin answers once zenohd is up; busybox wget is in the alpine image
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/*/router"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 5s

  scheduler:
    <<: *skylight
    command:
      - scheduler
      - ${SKYLIGHT_SCENARIO:-/app/scenarios/tiny.toml}
      - --rover=${SKYLIGHT_ROVER:-r1}
      - --journal=/data/journal-${SKYLIGHT_ROVER:-r1}.sqlite
      - --clock=sim            # follows the rover's reported mission time
      - --tls-dir=/certs
      - --connect=${ZENOH_ROUTER_ENDPOINT:-tls/router:7447}
    volumes:
      - ${SKYLIGHT_CERTS:-./certs}/scheduler-${SKYLIGHT_ROVER:-r1}:/certs:ro
      - scheduler-data:/data
    depends_on:
      router:
        condition: service_healthy
    healthcheck:
      # healthy = the scheduler's status queryable answers through the router
      test:
        - CMD
        - python
        - -c
        - >-
          import sys, zenoh; from pathlib import Path;
          from services.onboard.bus import BusSettings, TlsFiles, query_json;
          s = zenoh.open(BusSettings(mode='client',
          connect=('${ZENOH_ROUTER_ENDPOINT:-tls/router:7447}',),
          tls=TlsFiles.from_dir(Path('/certs'), 'scheduler-${SKYLIGHT_ROVER:-r1}')).to_config());
          sys.exit(0 if query_json(s, 'skylight/${SKYLIGHT_ROVER:-r1}/status', 2.0) else 1)
      interval: 10s
      timeout: 8s
      retries: 12
      start_period: 60s

  rover:
    <<: *skylight
    command:
      - rover-sim
      - ${SKYLIGHT_SCENARIO:-/app/scenarios/tiny.toml}
      - --rover=${SKYLIGHT_ROVER:-r1}
      - --outbox=/data/rover-${SKYLIGHT_ROVER:-r1}.sqlite
      - --clock=wall
      - --rate=${SKYLIGHT_MISSION_RATE:-1000}
      - --tls-dir=/certs
      - --connect=${ZENOH_ROUTER_ENDPOINT:-tls/router:7447}
    volumes:
      - ${SKYLIGHT_CERTS:-./certs}/${SKYLIGHT_ROVER:-r1}:/certs:ro
      - rover-data:/data
    depends_on:
      scheduler:
        condition: service_healthy
    healthcheck:
      # the outbox exists once the rover is up and has logged its first report
      test: ["CMD", "test", "-s", "/data/rover-${SKYLIGHT_ROVER:-r1}.sqlite"]
      interval: 10s
      timeout: 3s
      retries: 6
      start_period: 30s

  ground:
    <<: *skylight
    command:
      - ground
      - ${SKYLIGHT_SCENARIO:-/app/scenarios/tiny.toml}
      - --rover=${SKYLIGHT_ROVER:-r1}
      - --save=/recordings/live.rrd
      - --message-log=/recordings/messages.jsonl
      - --tls-dir=/certs
      - --connect=${ZENOH_ROUTER_ENDPOINT:-tls/router:7447}
    volumes:
      - ${SKYLIGHT_CERTS:-./certs}/ground:/certs:ro
      - recordings:/recordings
    depends_on:
      router:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "test", "-s", "/recordings/live.rrd"]
      interval: 10s
      timeout: 3s
      retries: 6
      start_period: 60s

  ray-head:
    <<: *skylight
    profiles: [campaign]
    stop_signal: SIGTERM
    entrypoint: ["ray"]
    command:
      - start
      - --head
      - --block
      - --port=6379
      - --ray-client-server-port=10001
      - --num-cpus=${RAY_HEAD_CPUS:-2}
      - --include-dashboard=false
      - --disable-usage-stats
    shm_size: 2gb              # Ray's object store lives in /dev/shm
    ports:
      - "${RAY_PORT:-6379}:6379"
      - "${RAY_CLIENT_PORT:-10001}:10001"
    volumes:
      - campaigns:/campaigns
    healthcheck:
      test: ["CMD", "ray", "status", "--address=127.0.0.1:6379"]
      interval: 10s
      timeout: 8s
      retries: 12
      start_period: 20s

  ray-worker:
    <<: *skylight
    profiles: [campaign]
    stop_signal: SIGTERM
    entrypoint: ["ray"]
    command:
      - start
      - --address=ray-head:6379
      - --block
      - --num-cpus=${RAY_WORKER_CPUS:-2}
      - --disable-usage-stats
    shm_size: 2gb
    depends_on:
      ray-head:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "ray", "status", "--address=ray-head:6379"]
      interval: 10s
      timeout: 8s
      retries: 12
      start_period: 20s

volumes:
  campaigns:
  scheduler-data:
  rover-data:
  recordings:
