# boxgrasp service, CPU only. Build from the repository root:
#   docker build -f docker/Dockerfile -t boxgrasp .
#   docker run -p 8000:8000 boxgrasp
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    BOXGRASP_HOST=0.0.0.0 BOXGRASP_PORT=8000
WORKDIR /app

# CPU only and no torch: the service runs the shipped network in numpy; torch (pinned in the
# `sim` extra) is for training offline.
COPY pyproject.toml README.md ./
COPY boxgrasp ./boxgrasp
COPY service ./service
COPY clients ./clients
RUN pip install --upgrade pip \
 && pip install . \
 && useradd --create-home --uid 10001 boxgrasp

USER boxgrasp
EXPOSE 8000 7447
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
  CMD python -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2).status != 200)"
CMD ["boxgrasp", "serve"]
