# One image for every ofnav service (sim, onboard, ground, linkemu); compose picks the command.
# The base image is a build argument: python:3.11-slim where a registry is reachable, or the local
# ofnav-base:bookworm that scripts/docker/setup.sh makes with debootstrap where none is.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}
# scripts/docker/build.sh removes the untagged images of earlier builds by this label.
LABEL org.ofnav.image="ofnav"

# Wheels built on the host (scripts/docker/setup.sh, scripts/docker/build.sh): the build needs no
# package index. The dependencies first, in their own layer, so that a change of ofnav's code
# reinstalls ofnav alone.
COPY build/wheels/deps /tmp/wheels/deps
RUN python3 -m venv /opt/ofnav \
    && /opt/ofnav/bin/pip install -q --no-index --no-cache-dir --find-links /tmp/wheels/deps /tmp/wheels/deps/*.whl \
    && rm -rf /tmp/wheels
# Checked against the installed dependencies (no --no-deps): a dependency added to pyproject.toml
# without new wheels fails here, by name.
COPY build/wheels/ofnav /tmp/wheels/ofnav
RUN /opt/ofnav/bin/pip install -q --no-index --no-cache-dir /tmp/wheels/ofnav/*.whl \
    && /opt/ofnav/bin/python -m protocol.mavlink.install \
    && rm -rf /tmp/wheels
ENV PATH=/opt/ofnav/bin:$PATH PYTHONUNBUFFERED=1
WORKDIR /srv/ofnav
CMD ["ofnav", "--help"]
