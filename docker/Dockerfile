# One image for every service of the cell: the command picks the service.
#   docker build -f docker/Dockerfile -t hrc-cell .
# PyTorch: the CPU build keeps the image small; point PIP_EXTRA_INDEX_URL at a CPU wheel
# index (or a local mirror) when building, otherwise pip may take a CUDA build of torch.
FROM python:3.11-slim

ARG PIP_EXTRA_INDEX_URL=""
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_EXTRA_INDEX_URL=${PIP_EXTRA_INDEX_URL}

WORKDIR /app
COPY pyproject.toml README.md ./
COPY common ./common
COPY services ./services
COPY launcher ./launcher
RUN pip install . && useradd --system --uid 10001 hrc
USER hrc

# Exec form, so SIGTERM reaches Python and the service stops cleanly with exit code 0.
ENTRYPOINT ["python", "-m"]
CMD ["services.router", "--listen", "tcp/0.0.0.0:7447"]
