# Image for docker-compose.yml: the fleet package and its configs.
# BASE_IMAGE: any image with Python >= 3.11 and venv; compose fills it from FLEET_BASE_IMAGE (default: the
# official Python image). With wheels in wheels/ (pip wheel . -w wheels: fleet's and its dependencies'), the
# build needs no package index.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}
WORKDIR /app
COPY pyproject.toml README.md ./
COPY fleet ./fleet
COPY agents ./agents
COPY bus ./bus
COPY configs ./configs
COPY wheels ./wheels
RUN python3 -m venv /opt/fleet \
    && if ls wheels/fleet-*.whl > /dev/null 2>&1; then /opt/fleet/bin/pip install --no-index --find-links wheels fleet ; \
       else /opt/fleet/bin/pip install --no-cache-dir . ; fi \
    && rm -rf wheels
ENV PATH=/opt/fleet/bin:$PATH
ENTRYPOINT []
