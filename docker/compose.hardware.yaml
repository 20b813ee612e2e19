# On the robot's Raspberry Pi 4, with the flight controller on USB and the Dynamixel bus on a U2D2.
# Set the servos up once first (torque off): docker compose run pliant pliant arm-setup "$PLIANT_ARM".
services:
  pliant:
    build: {context: .., dockerfile: docker/Dockerfile}
    image: pliant
    cap_add: [SYS_NICE]                # SCHED_FIFO for the flight core (it says at start what it got)
    stop_grace_period: 60s            # SIGTERM in flight lands first, then exits
    network_mode: host                # MAVLink over UDP from the autopilot, and the UI on the Pi's address
    devices:
      - /dev/ttyACM0:/dev/ttyACM0     # Pixhawk Cube (MAVLink)
      - /dev/ttyUSB0:/dev/ttyUSB0     # Dynamixel bus (XL-330 x 3)
    group_add: [dialout]
    environment:
      PLIANT_HOST: 0.0.0.0               # beyond loopback: HTTPS (self-signed in /data/tls, fingerprint printed)
      PLIANT_TLS_DIR: /data/tls
      # PLIANT_TLS_CERT: /data/tls/my.crt  # or a certificate of your own, with PLIANT_TLS_KEY
      PLIANT_FC: serial:///dev/ttyACM0:921600
      PLIANT_ARM: dynamixel:///dev/ttyUSB0?baud=1000000&ids=1,2,3
      PLIANT_FC_MODE: setpoint          # the Pixhawk runs the pose loop; "actuator" for custom firmware
      # PLIANT_FC_SETPOINT_MODE: "6"    # PX4: switch to offboard once setpoints stream (ArduCopter guided: 4)
      # PLIANT_FC_SIGNING_KEY: /run/secrets/mavlink_key
      PLIANT_RECORD_DIR: /data/records  # flight records (.mcap) and the raw MAVLink link (.tlog)
      PLIANT_TOKEN_FILE: /run/secrets/pliant_token
      PLIANT_VIEWER_TOKEN_FILE: /run/secrets/pliant_viewer_token
      PLIANT_PARAMS: /data/robot.toml
    secrets: [pliant_token, pliant_viewer_token]
    volumes: [/srv/pliant:/data]
    restart: unless-stopped
secrets:
  pliant_token: {file: /srv/pliant/token.txt}
  pliant_viewer_token: {file: /srv/pliant/viewer_token.txt}
