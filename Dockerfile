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
FROM python:3.11-slim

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
    && mkdir -p /app/runs \
    && chown swarm:swarm /app/runs

# Run from /app, not from the source tree: `python -c` and `python -m` then
# import the installed package, the one the `swarm` script runs. A named volume
# mounted on /app/runs starts with this directory's owner, so the user can write
# run directories there.
WORKDIR /app
USER swarm

CMD ["swarm", "--help"]
