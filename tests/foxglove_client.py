"""A minimal Foxglove WebSocket client (subprotocol ``foxglove.sdk.v1``) for the view tests.

Text frames are JSON control messages (serverInfo, advertise, ...); a binary frame whose
first byte is 1 is a message: opcode, uint32 subscription id, uint64 log time (ns), payload.
"""

from __future__ import annotations

import json
import struct
import time

from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


class FoxgloveClient:
    def __init__(self, url: str, open_timeout: float = 10.0) -> None:
        self._connection = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=open_timeout,
                                   max_size=None)
        self.ws = self._connection.__enter__()  # websockets wants its context entered
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}  # channel id -> advertised channel
        self._subscriptions: dict[int, int] = {}  # subscription id -> channel id
        self.received: dict[str, list[tuple[int, bytes]]] = {}  # topic -> (log time, payload)

    @property
    def subprotocol(self) -> str | None:
        return self.ws.subprotocol

    def topics(self) -> dict[str, dict]:
        return {c["topic"]: c for c in self.channels.values()}

    def _handle(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            message = json.loads(frame)
            if message.get("op") == "serverInfo":
                self.server_info = message
            elif message.get("op") == "advertise":
                for channel in message["channels"]:
                    self.channels[channel["id"]] = channel
            elif message.get("op") == "unadvertise":
                for cid in message["channelIds"]:
                    self.channels.pop(cid, None)
            return
        if frame and frame[0] == MESSAGE_DATA:
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            channel = self.channels.get(self._subscriptions.get(sub_id, -1))
            if channel is not None:
                self.received.setdefault(channel["topic"], []).append((log_time, frame[13:]))

    def pump(self, seconds: float, until=None) -> None:
        """Read frames for up to ``seconds``, or until ``until(self)`` holds."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if until is not None and until(self):
                return
            try:
                frame = self.ws.recv(timeout=max(0.01, min(0.2, deadline - time.monotonic())))
            except TimeoutError:
                continue
            self._handle(frame)

    def subscribe(self, topics: list[str]) -> None:
        by_topic = self.topics()
        subs = []
        for topic in topics:
            sub_id = len(self._subscriptions) + 1
            self._subscriptions[sub_id] = by_topic[topic]["id"]
            subs.append({"id": sub_id, "channelId": by_topic[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def close(self) -> None:
        self._connection.__exit__(None, None, None)
