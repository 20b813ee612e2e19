# The simulator backend: `docker compose -f docker/compose.sim.yaml up`, then open the printed URL.
services:
  pliant:
    build: {context: .., dockerfile: docker/Dockerfile}
    image: pliant
    cap_add: [SYS_NICE]                # SCHED_FIFO for the flight core (it says at start what it got)
    stop_grace_period: 60s            # SIGTERM in flight lands first, then exits
    # loopback only on the host (the container listens on 0.0.0.0: HTTPS); 8001: the teleop gateway
    ports: ["127.0.0.1:8000:8000", "127.0.0.1:8001:8001"]
    environment:
      PLIANT_BACKEND: sim
      PLIANT_TOKEN_FILE: /run/secrets/pliant_token
    secrets: [pliant_token]
    volumes: [records:/data]
secrets:
  pliant_token: {file: ./pliant_token.txt}   # create it: python -c "import secrets;print(secrets.token_urlsafe(24))" > docker/pliant_token.txt
volumes:
  records: {}
