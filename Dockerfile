# starnav: one image for dataset generation (pip bpy, Cycles/EEVEE on CPU) and training (torch).
#
#   docker build -t starnav .
#   docker run --rm -v "$PWD/data:/data" starnav                      # one generator shard (index 0)
#   docker run --rm -e JOB_COMPLETION_INDEX=3 -v "$PWD/data:/data" starnav
#   docker run --rm -v "$PWD:/work" starnav starnav-train /work/data --out /work/runs/r1
#
# CUDA: pip's default torch wheel for Linux x86_64 already carries the CUDA runtime, so the
# same image trains on GPUs given the NVIDIA container runtime (docker run --gpus all ...).
# For a smaller CPU-only image, or another CUDA, point pip at the matching PyTorch wheel index
# with --build-arg PIP_EXTRA_INDEX_URL=...; BASE may be any Debian image with Python 3.11.
ARG BASE=python:3.11-slim-bookworm
FROM ${BASE}

ARG PIP_EXTRA_INDEX_URL=""
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1

COPY apt-packages.txt /tmp/apt-packages.txt
# README "Install", step 1 (system libraries for pip bpy):
RUN apt-get update && apt-get install -y --no-install-recommends $(grep -v '^#' /tmp/apt-packages.txt) && rm -rf /var/lib/apt/lists/*

RUN useradd --create-home --uid 1000 starnav
WORKDIR /opt/starnav
COPY --chown=starnav:starnav . /opt/starnav
# README "Install", step 2:
RUN pip install -e ".[all]"

USER starnav
# The sensor model's compiled kernels (numba), compiled once into the image's cache:
RUN python -c "from starnav.sensor.warm import warm; assert warm()"
VOLUME ["/data"]
# Default: one Cycles shard of 500 pairs, its index from the batch scheduler (0 when unset).
ENV JOB_COMPLETION_INDEX=0
CMD ["python", "blender_gen/make.py", "--", "--shard-index-from-env", "JOB_COMPLETION_INDEX", "--shard-size", "500", "--out", "/data"]
