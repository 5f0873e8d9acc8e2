# The secure one-machine system in containers: the hub and every service from one image
# (docker/Dockerfile), with the settings of deploy/container-secure.toml.
#   eha secure init docker/secure --hosts hub,services     # once; keys stay on this machine
#   docker compose -f docker/compose.yaml up --build
#   docker compose -f docker/compose.yaml run --rm operator status
# Only the hub listens; nothing is published to the host unless you add a port mapping
# (then to tls/ only: `ports: ["7447:7447"]` on the hub, and the host name in its certificate).
x-service: &service
  image: eha-ftc
  depends_on: [hub]
  restart: on-failure
  volumes:
    - ./secure:/etc/eha/secure:ro

services:
  hub:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: eha-ftc
    command: ["--rig", "bench", "--hub", "tls/0.0.0.0:7447", "--secure-dir", "/etc/eha/secure",
              "--secure-host", "hub", "hub"]
    restart: on-failure
    volumes:
      - ./secure:/etc/eha/secure:ro
  simulator:
    <<: *service
    command: ["run", "simulator", "--config", "/app/deploy/container-secure.toml"]
  denoiser:
    <<: *service
    command: ["run", "denoiser", "--config", "/app/deploy/container-secure.toml"]
  fault-detector:
    <<: *service
    command: ["run", "fault-detector", "--config", "/app/deploy/container-secure.toml"]
  controller:
    <<: *service
    command: ["run", "controller", "--config", "/app/deploy/container-secure.toml"]
  recorder:
    <<: *service
    command: ["run", "recorder", "--config", "/app/deploy/container-secure.toml"]
  operator:
    <<: *service
    profiles: [tools]
    restart: "no"
    environment:
      EHA_RIG: bench
      EHA_HUB: tls/hub:7447
      EHA_SECURE_DIR: /etc/eha/secure
      EHA_SECURE_HOST: services
      EHA_USER: operator
