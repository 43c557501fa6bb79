# starnav: one image for dataset generation (pip bpy, Cycles/EEVEE on CPU) and training (torch).
#
#   docker build -t starnav .                                         # or: podman build -t starnav .
#   docker run --rm -v "$PWD/data:/data" starnav                      # one generator shard (index 0)
#   docker run --rm -e JOB_COMPLETION_INDEX=3 -v "$PWD/data:/data" starnav
#   docker run --rm -v "$PWD:/work" starnav starnav-train /work/data --out /work/runs/r1
#
# CUDA: pip's default torch wheel for Linux x86_64 already carries the CUDA runtime, so the
# same image trains on GPUs given the NVIDIA container runtime (docker run --gpus all ...).
# CPU-only (3.3 GB instead of 8.0; docs/guides/container.md):
#   --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
# TORCH: pip constraints (space-separated) for the build, e.g. "torch==2.14.1"; PIP_FIND_LINKS: a folder of wheels.
# BASE may be any Debian image with Python 3.11 and its venv module (python:3.11-slim-bookworm, or
# Debian bookworm with python3, python3-pip and python3-venv: scripts/check_container.sh builds one).
# Everything is installed into a venv (/opt/venv, first on PATH): Debian's own pip refuses
# system-wide installs (PEP 668).
ARG BASE=python:3.11-slim-bookworm
FROM ${BASE}

# Build-time only (ARGs reach RUN steps as environment variables; none stays in the image):
ARG PIP_EXTRA_INDEX_URL=""
ARG PIP_FIND_LINKS=""
ARG TORCH=""
ARG TORCH_INDEX_URL=""
ARG PIP_CONSTRAINT=/tmp/constraints.txt
# pip's CA bundle: the system's (a TLS-inspecting proxy's CA: bind-mount it and point PIP_CERT at it)
ARG PIP_CERT=/etc/ssl/certs/ca-certificates.crt
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/venv PATH=/opt/venv/bin:$PATH

COPY apt-packages.txt /tmp/apt-packages.txt
# README "Install", step 1 (system libraries for pip bpy):
RUN apt-get update && apt-get install -y --no-install-recommends $(grep -v '^#' /tmp/apt-packages.txt) && rm -rf /var/lib/apt/lists/*

# torch and torchvision first from TORCH_INDEX_URL when given (a CPU or CUDA wheel index), held there by constraints:
RUN useradd --create-home --uid 1000 starnav && python3 -m venv /opt/venv && echo "$TORCH" | tr ' ' '\n' > "$PIP_CONSTRAINT" \
    && if [ -n "$TORCH_INDEX_URL" ]; then pip install --index-url "$TORCH_INDEX_URL" torch torchvision \
        && pip freeze | grep -E '^(torch|torchvision)==' >> "$PIP_CONSTRAINT"; fi
WORKDIR /opt/starnav
COPY --chown=starnav:starnav . /opt/starnav
# README "Install", step 2 (pip is the venv's):
RUN pip install -e ".[all]"

USER starnav
# The sensor model's compiled kernels (numba), compiled once into the image's cache:
RUN python -c "from starnav.sensor.warm import warm; assert warm()"
VOLUME ["/data"]
# Default: one Cycles shard of 500 pairs, its index from the batch scheduler (0 when unset).
ENV JOB_COMPLETION_INDEX=0
CMD ["python", "blender_gen/make.py", "--", "--shard-index-from-env", "JOB_COMPLETION_INDEX", "--shard-size", "500", "--out", "/data"]
