"""See the swarm: a launch's run.mcap, its live Foxglove view, `swarm view`, `swarm replay`.

One secure `swarm launch --foxglove` of plume-consensus+ runs as a process; while
it flies, `swarm view` joins its router as the read-only viewer (with the
launch's credentials) and serves its own Foxglove WebSocket and recording. A
WebSocket client speaking the Foxglove protocol (the subprotocol the SDK
announces) connects to each: it receives ``serverInfo`` and the channel
advertisements, subscribes to the agent states and the Foxglove poses, and
decodes live agent positions. Afterwards: the launch's run.mcap opens with the
mcap reader, holds every channel and every agent's states over the run, and
holds the very states the live client decoded; `swarm replay` rebuilds a
summary.json and time series equal to the launch's; the viewer's recording
replays into a run directory of its own.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from conftest import free_tcp_port, wait_until
from mcap.reader import make_reader

from swarm.app.recording import CHANNELS, TOPIC_AGENTS, TOPIC_STATE, read_recording

websockets = pytest.importorskip("websockets")

pytestmark = [pytest.mark.integration, pytest.mark.system]

SUBPROTOCOL = "foxglove.sdk.v1"  # what foxglove-sdk's server accepts
DURATION_S = 40.0  # sim s of the launch
TIME_SCALE = 2.0


class FoxgloveClient:
    """A Foxglove WebSocket client in a thread: serverInfo, advertisements, and the
    decoded messages of the topics it subscribes to."""

    def __init__(self, port: int, topics: list[str]) -> None:
        self.port, self.topics = port, topics
        self.server_info: dict | None = None
        self.channels: dict[str, dict] = {}
        self.messages: dict[str, list[tuple[int, dict]]] = {t: [] for t in topics}
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self.thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self.thread.start()

    async def _main(self) -> None:
        try:
            deadline = time.monotonic() + 60.0
            while True:  # the server starts with the process: retry until it listens
                try:
                    ws = await websockets.connect(f"ws://127.0.0.1:{self.port}",
                                                  subprotocols=[SUBPROTOCOL], max_size=None)
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise
                    await asyncio.sleep(0.2)
            async with ws:
                assert ws.subprotocol == SUBPROTOCOL
                by_sub: dict[int, str] = {}
                while not self._stop.is_set():
                    try:
                        frame = await asyncio.wait_for(ws.recv(), 0.5)
                    except TimeoutError:
                        continue
                    if isinstance(frame, str):
                        msg = json.loads(frame)
                        if msg["op"] == "serverInfo":
                            self.server_info = msg
                        elif msg["op"] == "advertise":
                            subs = []
                            for ch in msg["channels"]:
                                self.channels[ch["topic"]] = ch
                                if ch["topic"] in self.topics:
                                    sub_id = len(by_sub) + 1
                                    by_sub[sub_id] = ch["topic"]
                                    subs.append({"id": sub_id, "channelId": ch["id"]})
                            if subs:
                                await ws.send(json.dumps({"op": "subscribe",
                                                          "subscriptions": subs}))
                    elif frame[0] == 0x01:  # messageData: op, u32 sub id, u64 log time, data
                        sub_id = int.from_bytes(frame[1:5], "little")
                        log_ns = int.from_bytes(frame[5:13], "little")
                        self.messages[by_sub[sub_id]].append((log_ns, json.loads(frame[13:])))
        except BaseException as err:  # noqa: BLE001 (reported by the test)
            self.error = err

    def close(self) -> None:
        self._stop.set()
        self.thread.join(10.0)


def _swarm(procs, name: str, *args: str) -> subprocess.Popen:
    return procs.start(name, "swarm", *args)


def test_launch_and_view_serve_foxglove_live_and_the_recording_replays(procs, tmp_path):
    run = tmp_path / "run"
    router_port, launch_fox, view_fox = free_tcp_port(), free_tcp_port(), free_tcp_port()
    launch = _swarm(procs, "launch", "launch", "plume-consensus+", "--out", str(run),
                    "--duration", str(DURATION_S), "--time-scale", str(TIME_SCALE),
                    "--router-port", str(router_port), "--foxglove", f"127.0.0.1:{launch_fox}")
    topics = [TOPIC_STATE, TOPIC_AGENTS]
    live = FoxgloveClient(launch_fox, topics)
    try:
        # The launch's credentials exist once its router is up; the viewer joins with them.
        assert wait_until(lambda: "launching plume-consensus+" in procs.log("launch"), 60.0), \
            procs.log("launch")[-2000:]
        view_dir = tmp_path / "view"
        view = _swarm(procs, "view", "view", "--connect", f"tls/127.0.0.1:{router_port}",
                      "--credentials", str(run / "credentials"), "--scenario", "plume-consensus+",
                      "--foxglove", f"127.0.0.1:{view_fox}", "--record", str(view_dir),
                      "--duration", "15", "--time-scale", str(TIME_SCALE))
        viewed = FoxgloveClient(view_fox, topics)
        try:
            for client, name in ((live, "launch"), (viewed, "view")):
                # Until every agent has been heard: on a loaded machine an agent may
                # start publishing seconds after the others (its vehicle arms late).
                ok = wait_until(lambda c=client: len(c.messages[TOPIC_STATE]) > 50
                                and len(c.messages[TOPIC_AGENTS]) > 5
                                and {m["agent_id"] for _, m in c.messages[TOPIC_STATE]}
                                == {1, 2, 3, 4}, 60.0)
                assert ok, (name, client.error, len(client.messages[TOPIC_STATE]),
                            procs.log(name)[-1500:])
                assert client.server_info is not None and client.server_info["op"] == \
                    "serverInfo"
                assert set(CHANNELS) <= set(client.channels), sorted(client.channels)
                assert client.channels[TOPIC_AGENTS]["schemaName"] == "foxglove.PosesInFrame"
                ids = {m["agent_id"] for _, m in client.messages[TOPIC_STATE]}
                assert ids == {1, 2, 3, 4}, (name, ids)
            assert view.wait(60.0) == 0, procs.log("view")[-2000:]
        finally:
            viewed.close()
        assert launch.wait(DURATION_S / TIME_SCALE + 90.0) == 0, procs.log("launch")[-3000:]
    finally:
        live.close()

    # The recording: every channel, every agent's states over the run.
    with open(run / "run.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert {c.topic for c in summary.channels.values()} == set(CHANNELS)
    rec = read_recording(run / "run.mcap")
    assert sorted(rec.states) == [1, 2, 3, 4]
    for aid, states in rec.states.items():
        stamps = [s.stamp for s in states]
        # From its first state to the end of the run. (An agent publishes once its
        # vehicle is armed; ten Python processes starting on two cores have been seen
        # to take the launch's whole start-up delay and 3 wall s more.)
        assert min(stamps) < 10.0 and max(stamps) > DURATION_S - 2.0, (aid, stamps[:3],
                                                                      stamps[-3:])
    # What the live client decoded is what the file holds, state for state.
    recorded = {(s.agent_id, s.seq): s.position for v in rec.states.values() for s in v}
    heard = [(m["agent_id"], m["seq"], m["position"]) for _, m in live.messages[TOPIC_STATE]]
    assert heard and all(recorded.get((a, q)) == p for a, q, p in heard), heard[:3]
    last_pose = live.messages[TOPIC_AGENTS][-1][1]["poses"]
    assert len(last_pose) == 4 and all(np.isfinite(p["position"]["x"]) for p in last_pose)

    # `swarm replay` gives back the launch's summary and series, exactly.
    replayed = tmp_path / "replayed"
    out = subprocess.run([sys.executable, "-m", "swarm", "replay", str(run), "--out",
                          str(replayed), "--no-figures"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    original = json.loads((run / "summary.json").read_text())
    again = json.loads((replayed / "summary.json").read_text())
    assert again == original
    a, b = np.load(run / "timeseries.npz"), np.load(replayed / "timeseries.npz")
    assert all(np.array_equal(a[k], b[k], equal_nan=True) for k in a.files)
    # The viewer's own recording replayed into a run directory too.
    viewed_summary = json.loads((view_dir / "summary.json").read_text())
    assert viewed_summary["recorded_by"] == "swarm view"
    assert sum(viewed_summary["states_recorded"].values()) > 100


def test_replay_refuses_what_is_not_a_recording(tmp_path):
    (tmp_path / "run.mcap").write_text("not mcap")
    out = subprocess.run([sys.executable, "-m", "swarm", "replay", str(tmp_path)],
                         capture_output=True, text=True, timeout=60)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1, out.stderr
    assert lines[0].startswith(f"swarm replay: error: RUN: {tmp_path / 'run.mcap'}: not a "
                               "readable MCAP recording"), lines
    missing = subprocess.run([sys.executable, "-m", "swarm", "replay", str(tmp_path / "nope")],
                             capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2 and "RUN: no recording at" in missing.stderr
