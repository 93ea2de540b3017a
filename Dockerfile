# The sim demo: the operator console on the simulated Panda.
#   docker build -t densepack . && docker run -p 8000:8000 -p 8080:8080 densepack
# then open http://localhost:8000/ (the 3D view is embedded from port 8080).
FROM python:3.11-slim-bookworm

# make runs the README's install path; the rest is what scripts/install.sh would apt-get
RUN apt-get update -qq \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends make libusb-1.0-0 libgl1 libegl1 libx11-6 libudev1 libgomp1 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/densepack
COPY pyproject.toml README.md Makefile ./
COPY scripts ./scripts
COPY core ./core
COPY robot ./robot
COPY server ./server
COPY bench ./bench
COPY cli ./cli
COPY config ./config
COPY web ./web
# the same pinned path as the README (torch==2.13.0 first, then the package), into /opt/densepack/.venv;
# torch from PyTorch's CPU index first: PyPI's x86_64 wheel pulls ~20 CUDA packages (GBs) the demo
# never uses, and 2.13.0+cpu satisfies the install's torch==2.13.0
RUN python -m venv .venv \
    && .venv/bin/pip install -q torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu \
    && EXTRAS= make install && rm -rf /root/.cache/pip

ENV PATH=/opt/densepack/.venv/bin:$PATH \
    OMP_NUM_THREADS=1
EXPOSE 8000 8080
# bind all interfaces inside the container; publish the ports to reach them
CMD ["densepack", "serve", "--host", "0.0.0.0"]
