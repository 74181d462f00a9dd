# boxgrasp: CPU-only image. Build from the repository root:
#   docker build -f docker/Dockerfile -t boxgrasp .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app

# torch is pinned exactly (pyproject.toml). To keep the image small, point pip at a CPU-only
# wheel index with --build-arg PIP_EXTRA_INDEX_URL=<your index>.
ARG PIP_EXTRA_INDEX_URL=
COPY pyproject.toml README.md ./
COPY boxgrasp ./boxgrasp
COPY service ./service
COPY clients ./clients
RUN pip install --upgrade pip \
 && pip install . \
 && useradd --create-home --uid 10001 boxgrasp

USER boxgrasp
# Until the service lands (issue 5) the image runs the decomposition of the shipped sample.
CMD ["boxgrasp", "decompose"]
