# One image for the four teleop services of docker-compose.yml (plant, link, viewer, operator).
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml requirements.lock README.md ./
COPY teleop ./teleop
COPY plant_server ./plant_server
COPY operator ./operator
COPY link ./link
COPY viewer ./viewer
RUN pip install --no-cache-dir -c requirements.lock . \
    && useradd --create-home teleop && mkdir -p /app/recordings && chown teleop /app/recordings
USER teleop
