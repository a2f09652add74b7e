# CPU image of the project: `drs` by default; the compose file runs Ray head and worker
# nodes and TensorBoard from the same image. Build from the repository root:
#   docker build -f docker/Dockerfile -t drs-quadruped:0.1.0 .
# or, where no registry serves base images, docker/build-image.sh (a Debian base made
# with debootstrap, this file built with buildah).
ARG BASE=python:3.11.7-slim-bookworm
FROM ${BASE}
# Where torch 2.13.0's CPU build comes from: its wheel index (dependencies too), or with
# TORCH_INDEX="" the wheel put in docker/wheels/ before the build (dependencies from PyPI).
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
# A CA bundle for pip where HTTPS goes through a proxy with its own certificate (unset: pip's).
ARG PIP_CERT

# One torch/OpenMP thread per Ray worker process (tuning/cluster.py sets the same default).
# A virtual environment: Debian's own python3 refuses system-wide pip installs (PEP 668).
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONUNBUFFERED=1 \
    OMP_NUM_THREADS=1 \
    MKL_NUM_THREADS=1 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH

WORKDIR /opt/drs
RUN python3 -m venv /opt/venv
# torch first: the pin of pyproject.toml without the CUDA build.
COPY docker/wheels/ /tmp/wheels/
# hadolint ignore=DL3013
RUN pip install --no-cache-dir torch==2.13.0+cpu --find-links /tmp/wheels ${TORCH_INDEX:+--index-url "$TORCH_INDEX"} \
    && rm -rf /tmp/wheels

COPY pyproject.toml README.md ./
COPY envs ./envs
COPY tuning ./tuning
COPY analysis ./analysis
# The project itself: every dependency is pinned in pyproject.toml; `cluster` adds Ray's
# dashboard, which serves Ray Jobs (ray job submit, KubeRay's RayJob) on a head node.
# hadolint ignore=DL3013
RUN pip install --no-cache-dir ".[train,jax,cluster]"
COPY experiments ./experiments

RUN useradd --create-home --uid 1000 drs && mkdir /runs && chown 1000:1000 /runs
USER 1000:1000
VOLUME ["/runs"]

ENTRYPOINT ["drs"]
CMD ["--help"]
