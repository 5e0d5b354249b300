# The skylight project image: every service (`skylight scheduler`, `rover-sim`, `ground`, ...)
# runs from it; compose.yaml picks the subcommand. Build: docker build -t skylight .
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    RERUN=on

RUN useradd --create-home --uid 1000 skylight

WORKDIR /app
COPY pyproject.toml README.md ./
COPY planner planner
COPY schemas schemas
COPY services services
COPY ground ground
COPY scenarios scenarios
# editable, so the code keeps finding scenarios/ next to it (services.missions.mission.SCENARIOS_DIR)
RUN pip install -e . \
    && mkdir -p /data /recordings \
    && chown skylight:skylight /data /recordings

USER skylight
# the prepare cache (.skylight-cache) and the SQLite files live in the working directory
WORKDIR /data
ENTRYPOINT ["skylight"]
CMD ["--help"]
