# The TidySim app image for docker-compose.yml (built once, shared by the migrate job and every
# app replica). torch first, pinned, as the CPU wheel: an unpinned torch pulls a multi-GB CUDA build.
FROM python:3.11-slim
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
RUN pip install --no-cache-dir torch==2.13.0 --index-url "$TORCH_INDEX_URL"
WORKDIR /app
# Only what the product needs (never a local .venv or database); an editable install, because
# the server finds its migrations and static files next to its code.
COPY pyproject.toml README.md ./
COPY server server
COPY model model
COPY sim_scenes sim_scenes
COPY migrations migrations
COPY static static
RUN pip install --no-cache-dir -e '.[phrases]'
