# CPU image of the project: `drs` by default; the compose file runs Ray head and worker
# nodes and TensorBoard from the same image. Build from the repository root:
#   docker build -f docker/Dockerfile -t drs-quadruped:0.1.0 .
FROM python:3.11.7-slim-bookworm

# One torch/OpenMP thread per Ray worker process (tuning/runner.py sets the same default).
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONUNBUFFERED=1 \
    OMP_NUM_THREADS=1 \
    MKL_NUM_THREADS=1

WORKDIR /opt/drs
# torch first, from the CPU wheel index: the pin of pyproject.toml without the CUDA build.
RUN pip install --no-cache-dir torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

COPY pyproject.toml README.md ./
COPY envs ./envs
COPY tuning ./tuning
COPY analysis ./analysis
# The project itself: every dependency is pinned in pyproject.toml.
# hadolint ignore=DL3013
RUN pip install --no-cache-dir ".[train]"
COPY experiments ./experiments

RUN useradd --create-home --uid 1000 drs && mkdir /runs && chown 1000:1000 /runs
USER 1000:1000
VOLUME ["/runs"]

ENTRYPOINT ["drs"]
CMD ["--help"]
