# pliant onboard image (Raspberry Pi 4: linux/arm64; also linux/amd64).
#   docker buildx build --platform linux/arm64,linux/amd64 -f docker/Dockerfile -t pliant .
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    PLIANT_HOST=0.0.0.0 PLIANT_PORT=8000 PLIANT_RECORD_DIR=/data/records PLIANT_TLS_DIR=/data/tls
# numpy, matplotlib and msgspec ship arm64 wheels; gcc covers the rest.
RUN apt-get update && apt-get install -y --no-install-recommends gcc && rm -rf /var/lib/apt/lists/*
RUN useradd --create-home --uid 1000 pliant && mkdir -p /data/records && chown -R pliant /data
WORKDIR /opt/pliant
COPY pyproject.toml README.md ./
COPY pliant pliant
COPY control control
COPY hardware hardware
COPY server server
COPY web web
# The compiled core (pliant/accel.py) is built while gcc and mypy are here; neither is needed to run it.
RUN pip install --no-cache-dir . mypy && pliant core build && pliant core status \
    && pip uninstall -y mypy && apt-get purge -y gcc && apt-get autoremove -y
USER pliant
# 8000: the API and the console; 8001 (PLIANT_PORT + 1): the teleop gateway (/ws/teleop only)
EXPOSE 8000 8001
VOLUME ["/data"]
# The link is HTTPS (self-signed certificate kept in /data/tls, or PLIANT_TLS_CERT/KEY): the check skips verification.
HEALTHCHECK --interval=10s --timeout=3s CMD python -c "import urllib.request,os,ssl; urllib.request.urlopen('https://127.0.0.1:%s/api/health' % os.environ.get('PLIANT_PORT','8000'), context=ssl._create_unverified_context())"
# The token comes from PLIANT_TOKEN, or from a file (a compose/docker secret) via the entrypoint.
ENTRYPOINT ["python", "-m", "pliant.container"]
CMD ["serve"]
