# Image for docker-compose.yml: the fleet package and its configs.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY fleet ./fleet
COPY agents ./agents
COPY bus ./bus
COPY configs ./configs
RUN pip install --no-cache-dir .
ENTRYPOINT []
