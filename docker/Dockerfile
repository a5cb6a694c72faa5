# missiond on a slim Python base, CPU-only torch, running as an unprivileged user.
FROM python:3.11-slim

ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/missiond

# torch first, from the CPU index: a bare torch requirement would pull a multi-GB CUDA build.
RUN pip install --index-url "${TORCH_INDEX_URL}" "torch==${TORCH_VERSION}"

COPY pyproject.toml README.md ./
COPY missiond ./missiond
COPY configs /etc/missiond
RUN pip install . \
    && groupadd --system --gid 10001 missiond \
    && useradd --system --uid 10001 --gid 10001 --home-dir /var/lib/missiond --create-home missiond

USER 10001:10001
WORKDIR /var/lib/missiond
VOLUME ["/var/lib/missiond"]

ENTRYPOINT ["missiond"]
CMD ["run", "/etc/missiond/default.toml", "--log-format", "json", "--set", "mission.state_dir=\"/var/lib/missiond\""]
