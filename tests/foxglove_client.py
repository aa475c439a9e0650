"""A minimal Foxglove WebSocket protocol client for the tests (RFC 6455 over a socket).

Connects to 127.0.0.1 only, reads the server's advertisements, subscribes to topics and
collects the binary message-data frames (opcode 0x01: u32 subscription id, u64 log time
[ns], payload). Written against the protocol, not the SDK, so it checks what a viewer
actually receives.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import threading
import time

SUBPROTOCOL = "foxglove.sdk.v1"  # what foxglove-sdk 0.30 accepts


class FoxgloveClient:
    def __init__(self, port: int, timeout: float = 5.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.02)
        key = base64.b64encode(os.urandom(16)).decode()
        request = (
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n"
        )
        self.sock.sendall(request.encode())
        self._buf = b""
        self._last_fin = True
        while b"\r\n\r\n" not in self._buf:
            self._buf += self._recv()
        head, self._buf = self._buf.split(b"\r\n\r\n", 1)
        if b" 101 " not in head.split(b"\r\n", 1)[0]:
            raise ConnectionError(f"handshake refused: {head[:200]!r}")
        self.channels: dict[str, dict] = {}  # topic -> advertised channel
        self.messages: dict[str, list[tuple[int, bytes]]] = {}  # topic -> (log time, data)
        self._subs: dict[int, str] = {}
        self._lock = threading.Lock()
        self._closed = False
        self._thread: threading.Thread | None = None

    def _recv(self) -> bytes:
        data = self.sock.recv(65536)
        if not data:
            raise ConnectionError("server closed the connection")
        return data

    def _parse(self) -> tuple[int, bytes, int] | None:
        """(opcode, payload, bytes used) of the first whole frame in the buffer, or None.
        Nothing is consumed until a frame is complete, so a read timeout loses nothing."""
        buf = self._buf
        if len(buf) < 2:
            return None
        b0, b1 = buf[0], buf[1]
        n, i = b1 & 0x7F, 2
        if n == 126:
            if len(buf) < 4:
                return None
            n, i = struct.unpack_from(">H", buf, 2)[0], 4
        elif n == 127:
            if len(buf) < 10:
                return None
            n, i = struct.unpack_from(">Q", buf, 2)[0], 10
        if b1 & 0x80:
            i += 4  # servers do not mask; skip a mask if one is there
        if len(buf) < i + n:
            return None
        self._last_fin = bool(b0 & 0x80)
        return b0 & 0x0F, buf[i : i + n], i + n

    def _frame(self) -> tuple[int, bytes]:
        opcode, payload = -1, b""
        while True:
            parsed = self._parse()
            if parsed is None:
                self._buf += self._recv()
                continue
            op, part, used = parsed
            self._buf = self._buf[used:]
            opcode = op if op != 0 else opcode
            payload += part
            if self._last_fin:
                return opcode, payload

    def _send_text(self, text: str) -> None:
        payload = text.encode()
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x81])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 65536:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        self.sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(payload)))

    def _handle(self, opcode: int, payload: bytes) -> None:
        if opcode == 1:
            msg = json.loads(payload)
            if msg.get("op") == "advertise":
                with self._lock:
                    for ch in msg["channels"]:
                        self.channels[ch["topic"]] = ch
        elif opcode == 2 and payload and payload[0] == 0x01:
            sub, t = struct.unpack_from("<IQ", payload, 1)
            with self._lock:
                topic = self._subs.get(sub)
                if topic is not None:
                    self.messages.setdefault(topic, []).append((t, payload[13:]))
        elif opcode == 9:  # ping: answer with a masked pong
            mask = os.urandom(4)
            body = bytes(c ^ mask[i % 4] for i, c in enumerate(payload))
            self.sock.sendall(bytes([0x8A, 0x80 | len(payload)]) + mask + body)
        elif opcode == 8:
            raise ConnectionError("server closed the connection")

    def wait_for_channels(self, topics: list[str], timeout: float = 5.0) -> None:
        deadline = time.monotonic() + timeout
        while not all(t in self.channels for t in topics):
            if time.monotonic() > deadline:
                raise TimeoutError(f"not advertised: {set(topics) - set(self.channels)}")
            self.sock.settimeout(max(0.01, deadline - time.monotonic()))
            self._handle(*self._frame())

    def subscribe(self, topics: list[str]) -> None:
        subs = []
        with self._lock:
            for i, topic in enumerate(topics, start=len(self._subs) + 1):
                self._subs[i] = topic
                subs.append({"id": i, "channelId": self.channels[topic]["id"]})
        self._send_text(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def start(self) -> None:
        """Read in a thread from now on (until close)."""

        def run() -> None:
            self.sock.settimeout(0.2)
            while not self._closed:
                try:
                    self._handle(*self._frame())
                except TimeoutError:
                    continue
                except (ConnectionError, OSError):
                    return

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def received(self, topic: str) -> list[tuple[int, bytes]]:
        with self._lock:
            return list(self.messages.get(topic, []))

    def close(self) -> None:
        self._closed = True
        if self._thread is not None:
            self._thread.join(2.0)
        self.sock.close()


def main(argv: list[str]) -> int:
    """``python tests/foxglove_client.py PORT``: subscribe to every channel, print the
    number of messages received when stdin closes (a viewer in its own process)."""
    import sys

    client = FoxgloveClient(int(argv[1]), timeout=60.0)
    client.sock.settimeout(5.0)
    deadline = time.monotonic() + 30.0
    while not client.channels and time.monotonic() < deadline:
        client._handle(*client._frame())
    time.sleep(0.2)  # the rest of the advertisements
    client.sock.settimeout(0.2)
    try:
        while True:
            client._handle(*client._frame())
    except (TimeoutError, OSError):
        pass
    client.subscribe(sorted(client.channels))
    client.start()
    sys.stdin.read()
    print(sum(len(m) for m in client.messages.values()), flush=True)
    client.close()
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv))
