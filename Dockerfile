# One image for every process of the swarm: the Zenoh router, the plume server,
# the simulated vehicles and the agents (docker-compose.yml picks the command).
#
#   docker build -t odor-swarm .
#   docker run --rm odor-swarm                      # swarm --help
#   docker run --rm odor-swarm swarm simulate --no-figures
#
# Every dependency ships manylinux wheels for CPython 3.11 (numpy, scipy,
# matplotlib, pydantic, eclipse-zenoh, pymavlink, fastcrc, lxml), so the slim
# image needs no compiler.
# The base is an argument so that machines without a registry can build on a
# local image with python3, venv and pip (tests/integration/test_compose.py).
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg

WORKDIR /src

# Dependencies first, read from pyproject.toml (tomllib is in 3.11's stdlib), so
# editing the code does not re-download ~150 MB of wheels on every build.
COPY pyproject.toml ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
    && pip install --no-cache-dir -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt

COPY . .
RUN pip install --no-cache-dir . \
    && useradd --create-home --uid 10001 --shell /usr/sbin/nologin swarm \
    && mkdir -p /app/runs /app/creds /app/state \
    && chown swarm:swarm /app/runs /app/creds /app/state \
    && chmod 0700 /app/creds /app/state

# Run from /app, not from the source tree: `python -c` and `python -m` then
# import the installed package, the one the `swarm` script runs. A named volume
# mounted on /app/runs (or /app/creds, /app/state) starts with this directory's
# owner and mode, so the user can write run directories (credentials, signing
# state) there and nobody else can read the credentials.
WORKDIR /app
USER swarm

CMD ["swarm", "--help"]
