"""A minimal client of the Foxglove WebSocket protocol (``foxglove.sdk.v1``), for the tests and
the benchmark: what the Foxglove app does with ``foxglove_bridge``, reduced to subscribing to
every advertised channel and keeping what arrives.

    with FoxgloveClient("ws://127.0.0.1:8765") as client:
        client.wait_for_channels({"/acrl/pose"}, timeout=10)
        ...
        client.json("/acrl/pose")   # decoded payloads, in arrival order

The server's text frames are JSON (``serverInfo``, ``advertise``, ...); its binary frames of
opcode 1 are messages: ``u8 opcode, u32 subscription id, u64 log time (ns), payload``, all
little-endian.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from pathlib import Path

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 1
HEADER = struct.Struct("<BIQ")


def start_bridge(env: dict[str, str], log_path: Path, **params):
    """``foxglove_bridge`` as a child process on any free port (unless ``port`` is given):
    ``(process, url)`` once its log names the address it serves."""
    from acrl_sim.launch import NodeProcess, wait_until

    bridge = NodeProcess(
        "acrl_sim", "foxglove_bridge", {"port": 0, **params}, env=env, log_path=log_path
    )

    def url() -> str | None:
        for line in log_path.read_text().splitlines() if log_path.exists() else []:
            if "serving ws://" in line:
                return line.split("serving ", 1)[1].split(" ", 1)[0]
        return None

    if not wait_until(lambda: url() is not None or bridge.poll() is not None, 30):
        bridge.stop()
        raise RuntimeError(f"foxglove_bridge did not start:\n{bridge.log_tail()}")
    if bridge.poll() is not None:
        raise RuntimeError(f"foxglove_bridge exited with {bridge.poll()}:\n{bridge.log_tail()}")
    return bridge, url()


class FoxgloveClient:
    """Subscribes to each channel as it is advertised; ``messages[topic]`` holds
    ``(log_time_ns, payload bytes)`` in arrival order. Runs in a background thread."""

    def __init__(self, url: str, open_timeout: float = 10.0) -> None:
        # entered as websockets asks (closed in close())
        self.ws = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=open_timeout).__enter__()
        self.channels: dict[int, dict] = {}  #: channel id -> its advertisement
        self.topics: dict[int, str] = {}  #: subscription id -> topic
        self.messages: dict[str, list[tuple[int, bytes]]] = {}
        self.server_info: dict | None = None
        self.lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for frame in self.ws:
                if isinstance(frame, bytes):
                    self._on_binary(frame)
                else:
                    self._on_text(json.loads(frame))
        except ConnectionClosed:
            pass

    def _on_text(self, msg: dict) -> None:
        if msg.get("op") == "serverInfo":
            self.server_info = msg
        elif msg.get("op") == "advertise":
            subs = []
            with self.lock:
                for ch in msg["channels"]:
                    self.channels[ch["id"]] = ch
                    sub_id = len(self.topics) + 1
                    self.topics[sub_id] = ch["topic"]
                    self.messages.setdefault(ch["topic"], [])
                    subs.append({"id": sub_id, "channelId": ch["id"]})
            self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def _on_binary(self, frame: bytes) -> None:
        if frame[0] != MESSAGE_DATA:
            return
        _, sub_id, log_time = HEADER.unpack_from(frame)
        with self.lock:
            self.messages[self.topics[sub_id]].append((log_time, frame[HEADER.size :]))

    def wait_for_channels(self, topics: set[str], timeout: float) -> bool:
        """True once every topic is advertised (and so subscribed to)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if topics <= set(self.topics.values()):
                    return True
            time.sleep(0.02)
        return False

    def json(self, topic: str) -> list[dict]:
        """The JSON payloads received on ``topic``."""
        with self.lock:
            return [json.loads(p) for _, p in self.messages.get(topic, [])]

    def raw(self, topic: str) -> list[tuple[int, bytes]]:
        with self.lock:
            return list(self.messages.get(topic, []))

    def close(self) -> None:
        self.ws.close()
        self._thread.join(timeout=5.0)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *_) -> None:
        self.close()
