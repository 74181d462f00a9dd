# A zenoh router and two stateless boxgrasp replicas. From the repository root:
#   docker compose -f docker/compose.yaml up --build
# HTTP: replica 1 on :8001, replica 2 on :8002 (put any HTTP load balancer in front).
# zenoh: robots connect to the router at tcp/<host>:7447; a plain query on boxgrasp/plan is
# planned once (by the leader replica), and the typed ZenohClient spreads its calls over both. Clouds streamed to boxgrasp/<robot>/cloud are planned by the replica whose
# BOXGRASP_ZENOH_ROBOTS matches the robot (here replica 1 all of them; split the robots between
# replicas with key-expression chunks such as arm-$* and cam-$*, or each plans every cloud).
services:
  router:
    image: eclipse/zenoh:1.10.2  # the replicas' eclipse-zenoh version
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports: ["7447:7447"]

  boxgrasp-1: &replica
    build: {context: .., dockerfile: docker/Dockerfile}
    environment:
      BOXGRASP_ZENOH_MODE: client
      BOXGRASP_ZENOH_CONNECT: '["tcp/router:7447"]'
      BOXGRASP_ZENOH_SCOUTING: "false"
    depends_on: [router]
    ports: ["8001:8000"]
    restart: unless-stopped
    cpus: 2  # the workers follow this (the cgroup CPU quota)
    shm_size: 512m  # big clouds reach the workers through /dev/shm (Docker's default: 64 MB)
    stop_grace_period: 45s  # over the service's 30 s drain (Docker's default kills after 10 s)

  boxgrasp-2:
    <<: *replica
    environment:
      BOXGRASP_ZENOH_MODE: client
      BOXGRASP_ZENOH_CONNECT: '["tcp/router:7447"]'
      BOXGRASP_ZENOH_SCOUTING: "false"
      BOXGRASP_ZENOH_ROBOTS: ""  # queries only: replica 1 plans the streams
    ports: ["8002:8000"]
