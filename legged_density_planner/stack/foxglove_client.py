"""A minimal Foxglove WebSocket client (the `websockets` package): what the tests and the
benchmark use to watch a run as the Foxglove app does (connect with the SDK's subprotocol,
read the advertisements, subscribe, receive message data). Not a viewer: it keeps bytes."""

from __future__ import annotations

import json
import struct
import threading
import time

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01          # binary opcode: subscription id (u32), log time (u64), payload


class FoxgloveClient:
    """A Foxglove WebSocket client on a thread: connects (retrying until the server is up),
    subscribes to ``wanted`` topics (None: every channel) as soon as they are advertised, keeps
    what arrives in ``messages`` ({topic: [(log time ns, payload bytes)]})."""

    def __init__(self, port: int, wanted=None, connect_timeout: float = 120.0):
        self.port, self.connect_timeout = port, connect_timeout
        self.wanted = None if wanted is None else tuple(wanted)
        self.server_info = None
        self.channels: dict = {}
        self.messages: dict = {t: [] for t in self.wanted or ()}
        self.error = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        from websockets.sync.client import connect

        deadline = time.monotonic() + self.connect_timeout
        ws = None
        while ws is None and not self._stop.is_set():
            try:
                ws = connect(f"ws://127.0.0.1:{self.port}", subprotocols=[SUBPROTOCOL], open_timeout=2)
            except OSError:
                if time.monotonic() > deadline:
                    self.error = "no server"
                    return
                time.sleep(0.1)
        if ws is None:
            return
        by_sub = {}
        with ws:
            while not self._stop.is_set():
                try:
                    msg = ws.recv(timeout=0.1)
                except TimeoutError:
                    continue
                except Exception as exc:       # noqa: BLE001 - the server went away at the end of the run
                    self.error = self.error or repr(exc)
                    return
                if isinstance(msg, str):
                    data = json.loads(msg)
                    if data["op"] == "serverInfo":
                        self.server_info = data
                    elif data["op"] == "advertise":
                        subs = []
                        for ch in data["channels"]:
                            self.channels[ch["topic"]] = ch
                            if self.wanted is None or ch["topic"] in self.wanted:
                                self.messages.setdefault(ch["topic"], [])
                                by_sub[len(by_sub) + 1] = ch["topic"]
                                subs.append({"id": len(by_sub), "channelId": ch["id"]})
                        if subs:
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                elif msg[0] == MESSAGE_DATA:
                    sub, log_time = struct.unpack_from("<IQ", msg, 1)
                    self.messages[by_sub[sub]].append((log_time, bytes(msg[13:])))

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=10)
