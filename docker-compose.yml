# ofnav in containers: the four processes of `ofnav up`, one container each, from one image.
#
#   scripts/docker/setup.sh     once: Docker engine, base image, wheels, the image (see the script)
#   scripts/docker/build.sh     the image again, after a change of the code
#   .venv/bin/ofnav keygen      the radio signing key in config/radio.key and the access token in
#                               config/access.token (once; never committed)
#   docker-compose up           (OFNAV_ONBOARD_TEST_TRUTH_ESTIMATOR=true to fly on simulator truth, TEST ONLY)
#
# Each physical link of docs/architecture.md section 4 is its own network, and a container is on the networks of
# its links only, so traffic cannot go round a cut: the ground and the onboard share none, the radio
# reaches the onboard only through the link emulator. `docker network disconnect <project>_radio_vehicle
# <onboard container>` is a dead radio. A connecting side names the listening container by its name on
# the link's network (e.g. `onboard-radio`, known on radio_vehicle alone): a container's service name
# would resolve to any of its networks (the ground's radio to the link emulator could take the operator's
# network). The link networks are internal; the operator's network (the GCS port, the control links of
# the ground and the link emulator) is not. A daemon with iptables also keeps packets from crossing
# between networks; one without (scripts/docker/setup.sh's) lets the host route between them, and the
# separation rests on the names: no container is given an address on a network it is not on.
#
# The configuration is config/ofnav.toml, mounted read-only with the signing key next to it; the
# endpoints are overridden as `ofnav up` would (OFNAV_* variables, protocol/runtime/config.py): each listening
# side binds every address of its container (0.0.0.0: a listener survives its network being
# disconnected and connected again with a new address), on the port config/ofnav.toml gives it.
#
# Variables read here: OFNAV_COMPOSE_CONFIG_DIR (the folder mounted as the configuration, default
# ./config), OFNAV_COMPOSE_GCS_PORT (the host port of the GCS, default 8080, always on 127.0.0.1),
# OFNAV_COMPOSE_MAVLINK_PORT (the host UDP port of the ground's MAVLink endpoint, default 14580, always
# on 127.0.0.1: QGroundControl's UDP link to it, mavproxy.py --master=udpout:127.0.0.1:14580),
# OFNAV_IMAGE (default ofnav:latest), OFNAV_BASE_IMAGE (the Dockerfile's BASE_IMAGE, default
# python:3.11-slim; scripts/docker/build.sh uses the local ofnav-base:bookworm when there is one), and
# OFNAV_ONBOARD_TEST_TRUTH_ESTIMATOR, passed to the containers when set (as `ofnav up
# --test-truth-estimator` sets it); unset, config/ofnav.toml decides.

x-ofnav: &ofnav
  image: ${OFNAV_IMAGE:-ofnav:latest}
  build:
    context: .
    args:
      BASE_IMAGE: ${OFNAV_BASE_IMAGE:-python:3.11-slim}
  # A small init as PID 1: forwards SIGTERM to the process and reaps the camera renderer's worker.
  init: true
  volumes:
    - ${OFNAV_COMPOSE_CONFIG_DIR:-./config}:/srv/ofnav/config:ro
  environment: &environment
    OFNAV_CONFIG: /srv/ofnav/config/ofnav.toml
    OFNAV_ONBOARD_TEST_TRUTH_ESTIMATOR:
    # radio: ground -> linkemu-radio:7446 (the emulator's ground side) -> onboard-radio:7447
    OFNAV_LINKS_RADIO_LISTEN: udp/0.0.0.0:7447
    OFNAV_LINKS_RADIO_CONNECT: udp/onboard-radio:7447
    OFNAV_LINKS_RADIO_RELAY_LISTEN: udp/0.0.0.0:7446
    OFNAV_LINKS_RADIO_RELAY_CONNECT: udp/linkemu-radio:7446
    # on-vehicle wiring and the test-only truth feed: onboard -> sim
    OFNAV_LINKS_WIRING_LISTEN: udp/0.0.0.0:7448
    OFNAV_LINKS_WIRING_CONNECT: udp/sim-wiring:7448
    OFNAV_LINKS_TRUTH_FEED_LISTEN: udp/0.0.0.0:7451
    OFNAV_LINKS_TRUTH_FEED_CONNECT: udp/sim-wiring:7451
    # video and truth downlinks: ground -> sim
    OFNAV_LINKS_VIDEO_LISTEN: udp/0.0.0.0:7449
    OFNAV_LINKS_VIDEO_CONNECT: udp/sim-video:7449
    OFNAV_LINKS_TRUTH_LISTEN: udp/0.0.0.0:7450
    OFNAV_LINKS_TRUTH_CONNECT: udp/sim-truth:7450
    # control links on the operator's network: `ofnav link ...` and the GCS -> linkemu, operator -> ground
    # They listen beyond loopback (the operator's network), meant: every request carries the access
    # token (config/access.token, which `ofnav keygen` writes and the clients read).
    OFNAV_LINKS_LINKEMU_CONTROL_LISTEN: udp/0.0.0.0:7452
    OFNAV_LINKS_LINKEMU_CONTROL_CONNECT: udp/linkemu-control:7452
    OFNAV_LINKS_LINKEMU_CONTROL_ALLOW_REMOTE: "true"
    OFNAV_LINKS_GCS_CONTROL_LISTEN: udp/0.0.0.0:7453
    OFNAV_LINKS_GCS_CONTROL_CONNECT: udp/ground-control:7453
    OFNAV_LINKS_GCS_CONTROL_ALLOW_REMOTE: "true"

services:
  sim:
    <<: *ofnav
    command: ["python", "-m", "sim"]
    networks:
      wiring: {aliases: [sim-wiring]}
      video: {aliases: [sim-video]}
      truth: {aliases: [sim-truth]}

  linkemu:
    <<: *ofnav
    command: ["python", "-m", "sim.linkemu"]
    networks:
      radio_ground: {aliases: [linkemu-radio]}
      radio_vehicle: {}
      operator: {aliases: [linkemu-control]}

  onboard:
    <<: *ofnav
    command: ["python", "-m", "onboard"]
    networks:
      radio_vehicle: {aliases: [onboard-radio]}
      wiring: {}
    depends_on: [sim, linkemu]

  ground:
    <<: *ofnav
    command: ["python", "-m", "ground"]
    environment:
      <<: *environment
      # The panel must be reachable through the published port, so it binds the container's addresses,
      # meant; it then asks for the access token: open http://127.0.0.1:8080/?token=<config/access.token>.
      OFNAV_GROUND_GCS_HOST: 0.0.0.0
      OFNAV_GROUND_GCS_ALLOW_REMOTE: "true"
      # So must the MAVLink endpoint: another address than loopback, meant (allow_remote), inside the
      # container only; the host publishes it on its 127.0.0.1 alone. A station writes first (from the
      # container, the peers 127.0.0.1:14550 and :14540 would be its own loopback): no peers.
      OFNAV_MAVLINK_LISTEN: udp/0.0.0.0:14580
      OFNAV_MAVLINK_ALLOW_REMOTE: "true"
      OFNAV_MAVLINK_GCS_PEER: ""
      OFNAV_MAVLINK_API_PEER: ""
      # Datagrams through the published port come from the Docker network's gateway, an address of
      # Docker's private pools (172.17.0.0/16 up, 192.168.0.0/16), not from loopback.
      OFNAV_MAVLINK_ALLOWED_CLIENTS: "172.16.0.0/12, 192.168.0.0/16"
    networks:
      radio_ground: {}
      video: {}
      truth: {}
      operator: {aliases: [ground-control]}
    ports:
      - 127.0.0.1:${OFNAV_COMPOSE_GCS_PORT:-8080}:8080
      - 127.0.0.1:${OFNAV_COMPOSE_MAVLINK_PORT:-14580}:14580/udp
    depends_on: [sim, linkemu, onboard]

networks:
  radio_ground:     # the ground's radio modem <-> the link emulator
    internal: true
  radio_vehicle:    # the link emulator <-> the vehicle's radio modem
    internal: true
  wiring:           # on-vehicle wiring: sim (sensors, actuators) <-> onboard
    internal: true
  video:            # the camera's video downlink: sim -> ground
    internal: true
  truth:            # the simulator's truth: sim -> ground (display and evaluation only)
    internal: true
  operator:         # the operator's side: the GCS port, the control links
