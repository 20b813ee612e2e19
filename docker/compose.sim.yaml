# The simulator backend: `docker compose -f docker/compose.sim.yaml up`, then open the printed URL.
services:
  pliant:
    build: {context: .., dockerfile: docker/Dockerfile}
    image: pliant
    ports: ["127.0.0.1:8000:8000"]   # loopback only on the host; put a TLS proxy in front to expose it
    environment:
      PLIANT_BACKEND: sim
      PLIANT_TOKEN_FILE: /run/secrets/pliant_token
    secrets: [pliant_token]
    volumes: [records:/data]
secrets:
  pliant_token: {file: ./pliant_token.txt}   # create it: python -c "import secrets;print(secrets.token_urlsafe(24))" > docker/pliant_token.txt
volumes:
  records: {}
