# driftcomp API / worker image.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
COPY pyproject.toml README.md ./
COPY models ./models
COPY service ./service
COPY migrations ./migrations
RUN pip install . \
    && useradd --create-home --uid 10001 drift \
    && mkdir -p /data && chown drift /data

USER drift
WORKDIR /data
ENV DRIFT_DATABASE_URL=sqlite:////data/drift.db \
    DRIFT_PORT=8000 \
    DRIFT_STREAM_PORT=8001

# the API (and the stream, for browsers), and the stream's data plane
EXPOSE 8000 8001
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD python -c "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('DRIFT_PORT', '8000'), timeout=2)"

CMD ["drift", "serve", "--host", "0.0.0.0"]
