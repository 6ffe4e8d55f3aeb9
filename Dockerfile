# One image for both processes (docker-compose.yml). The crane model compiles on first start
# (gcc, ~25 s) into the cache volume.
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends gcc libc6-dev && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md ./
COPY protocol protocol
COPY plant_server plant_server
COPY rt_controller rt_controller
COPY configs configs
RUN pip install --no-cache-dir .
ENV KBC_CACHE_DIR=/cache
