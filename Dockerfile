# The skylight project image: every service (`skylight scheduler`, `rover-sim`, `ground`, ...)
# runs from it; compose.yaml picks the subcommand. Build: docker build -t skylight .
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    RERUN=on

RUN useradd --create-home --uid 1000 skylight

WORKDIR /app
COPY pyproject.toml uv.lock README.md ./
COPY planner planner
COPY schemas schemas
COPY services services
COPY ground ground
COPY scenarios scenarios
# the locked versions (uv.lock, as `make` installs them), then the package itself, not
# editable: the built-in scenarios are package data (scenarios.builtin)
RUN pip install uv==0.13.15 \
    && uv export --frozen --no-dev --no-emit-project --format requirements-txt -o /tmp/req.txt \
    && uv pip install --system -r /tmp/req.txt . \
    && rm -rf /app/build /tmp/req.txt \
    && mkdir -p /data /recordings \
    && chown skylight:skylight /data /recordings

USER skylight
# the prepare cache (.skylight-cache) and the SQLite files live in the working directory
WORKDIR /data
ENTRYPOINT ["skylight"]
CMD ["--help"]
