# Handover Lab rating server. Same start-up as `make run`: migrations, then uvicorn.
# The database (SQLite by default) and the trial files live on the /data volume.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    HANDOVER_DATABASE_URL=sqlite:////data/handover.db \
    HANDOVER_DATA_DIR=/data/trials \
    HANDOVER_HOST=0.0.0.0 HANDOVER_PORT=8000

RUN useradd --create-home --uid 10001 handover && mkdir /data && chown handover /data
WORKDIR /app
# pybullet builds from source: it needs a compiler.
RUN apt-get update && apt-get install -y --no-install-recommends g++ \
    && rm -rf /var/lib/apt/lists/*
COPY pyproject.toml README.md alembic.ini ./
COPY sim sim
COPY app app
COPY bench bench
COPY migrations migrations
COPY frontend frontend
RUN pip install --no-cache-dir -e '.[postgresql]' && chown -R handover /app

USER handover
VOLUME ["/data"]
EXPOSE 8000
# `handover serve` applies the migrations, then runs uvicorn (one process; it owns the pool).
CMD ["handover", "serve"]
