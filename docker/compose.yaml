# The cell on Docker: a zenoh router with authentication and access control, and every
# service as its own container (one image). Before `docker compose up`, create the secrets:
#   python -m launcher secrets docker/secrets
# Run a second cell with another project name, HRC_CELL and a free host port, e.g.
#   HRC_CELL=cell2 HRC_ROUTER_PORT=7448 docker compose -p cell2 up
# Scale a service with `docker compose up --scale workcell_sim=2` (instances take the
# container's host name, so their liveliness tokens and status keys never collide).
name: hrc-cell

x-service: &service
  image: hrc-cell:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  restart: unless-stopped
  stop_signal: SIGTERM
  stop_grace_period: 10s
  depends_on:
    router:
      condition: service_healthy

services:
  router:
    image: hrc-cell:latest
    build:
      context: ..
      dockerfile: docker/Dockerfile
    restart: unless-stopped
    command: ["services.router", "--listen", "tcp/0.0.0.0:7447",
              "--auth-dictionary", "/run/secrets/credentials"]
    environment:
      HRC_CELL: ${HRC_CELL:-cell1}
      HRC_SAFETY_IDENTITIES: safety_fis
    secrets: [credentials]
    ports:
      - "${HRC_ROUTER_PORT:-7447}:7447"
    healthcheck:
      test: ["CMD", "python", "-m", "launcher", "health", "--tcp", "127.0.0.1:7447"]
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 5s

  robot_bridge:
    <<: *service
    command: ["services.robot_bridge", "--cell", "${HRC_CELL:-cell1}",
              "--connect", "tcp/router:7447", "--mode", "client"]
    environment:
      HRC_USER: robot_bridge
      HRC_PASSWORD_FILE: /run/secrets/robot_bridge_password
      HRC_RATE_HZ: "125"
      HRC_WATCHDOG_TIMEOUT_S: "0.1"
    secrets: [robot_bridge_password]
    healthcheck:
      test: ["CMD", "python", "-m", "launcher", "health", "--service", "robot_bridge",
             "--cell", "${HRC_CELL:-cell1}", "--connect", "tcp/router:7447"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 10s

  workcell_sim:
    <<: *service
    command: ["services.workcell_sim", "--cell", "${HRC_CELL:-cell1}",
              "--connect", "tcp/router:7447", "--mode", "client"]
    environment:
      HRC_USER: workcell_sim
      HRC_PASSWORD_FILE: /run/secrets/workcell_sim_password
      HRC_CLOCK: realtime
    secrets: [workcell_sim_password]
    depends_on:
      router:
        condition: service_healthy
      # Sensor fusion fits its backgrounds on the first frames, of an empty cell only if it
      # is up before the simulated worker walks in (--worker-delay-s, 2 s): else a camera's
      # fit waits until the worker has left the cell.
      sensor_fusion:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-m", "launcher", "health", "--service", "workcell_sim",
             "--cell", "${HRC_CELL:-cell1}", "--connect", "tcp/router:7447"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 15s

  sensor_fusion:
    <<: *service
    command: ["services.sensor_fusion", "--cell", "${HRC_CELL:-cell1}",
              "--connect", "tcp/router:7447", "--mode", "client",
              "--background-dir", "/data/background"]
    environment:
      HRC_USER: sensor_fusion
      HRC_PASSWORD_FILE: /run/secrets/sensor_fusion_password
    secrets: [sensor_fusion_password]
    volumes:
      - background:/data/background
    healthcheck:
      test: ["CMD", "python", "-m", "launcher", "health", "--service", "sensor_fusion",
             "--cell", "${HRC_CELL:-cell1}", "--connect", "tcp/router:7447"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 15s

  safety_fis:
    <<: *service
    command: ["services.safety_fis", "--cell", "${HRC_CELL:-cell1}",
              "--connect", "tcp/router:7447", "--mode", "client"]
    environment:
      # The router lets only this identity publish speed overrides (HRC_SAFETY_IDENTITIES).
      HRC_USER: safety_fis
      HRC_PASSWORD_FILE: /run/secrets/safety_fis_password
    secrets: [safety_fis_password]
    healthcheck:
      test: ["CMD", "python", "-m", "launcher", "health", "--service", "safety_fis",
             "--cell", "${HRC_CELL:-cell1}", "--connect", "tcp/router:7447"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 10s

  predictor:
    <<: *service
    # Without a model it runs and says so in its status. Make one into the volume with
    #   docker compose run --rm predictor services.predictor default-model \
    #     --out /data/models/region_model.npz
    command: ["services.predictor", "--cell", "${HRC_CELL:-cell1}",
              "--connect", "tcp/router:7447", "--mode", "client",
              "--model", "/data/models/region_model.npz"]
    environment:
      HRC_USER: predictor
      HRC_PASSWORD_FILE: /run/secrets/predictor_password
    secrets: [predictor_password]
    volumes:
      - models:/data/models
    healthcheck:
      test: ["CMD", "python", "-m", "launcher", "health", "--service", "predictor",
             "--cell", "${HRC_CELL:-cell1}", "--connect", "tcp/router:7447"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 15s

volumes:
  background:
  models:

secrets:
  credentials:
    file: ./secrets/credentials.txt
  robot_bridge_password:
    file: ./secrets/robot_bridge.password
  workcell_sim_password:
    file: ./secrets/workcell_sim.password
  sensor_fusion_password:
    file: ./secrets/sensor_fusion.password
  safety_fis_password:
    file: ./secrets/safety_fis.password
  predictor_password:
    file: ./secrets/predictor.password
