"""A minimal client of the Foxglove WebSocket protocol, for the view's tests and bench.

What the Foxglove app does, reduced to what the tests need: connect with the subprotocol
``foxglove.sdk.v1``, read ``serverInfo`` and the ``advertise`` / ``unadvertise`` of channels,
``subscribe`` to a channel and receive its binary message-data frames::

    opcode 0x01 (uint8) | subscription id (uint32 LE) | log time [ns] (uint64 LE) | payload

A thread receives; messages are kept per subscription as ``(log_time_ns, payload)``.
"""

from __future__ import annotations

import itertools
import json
import struct
import threading
import time

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOL = 'foxglove.sdk.v1'
MESSAGE_DATA = 0x01
_HEAD = struct.Struct('<BIQ')


class FoxgloveClient:
    """Connect to ``url`` (``ws://host:port``); close with :meth:`close` or as a context."""

    def __init__(self, url: str, timeout: float = 10.0) -> None:
        self.ws = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=timeout, max_size=None,
                          legacy=True)
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}
        self.messages: dict[int, list[tuple[int, bytes]]] = {}
        self.errors: list[str] = []
        self._ids = itertools.count(1)
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for frame in self.ws:
                with self._cond:
                    if isinstance(frame, str):
                        self._control(json.loads(frame))
                    else:
                        op, sid, log_ns = _HEAD.unpack_from(frame)
                        if op == MESSAGE_DATA:
                            self.messages.setdefault(sid, []).append(
                                (log_ns, bytes(frame[_HEAD.size:])))
                    self._cond.notify_all()
        except ConnectionClosed:
            pass

    def _control(self, msg: dict) -> None:
        op = msg.get('op')
        if op == 'serverInfo':
            self.server_info = msg
        elif op == 'advertise':
            for ch in msg['channels']:
                self.channels[int(ch['id'])] = ch
        elif op == 'unadvertise':
            for cid in msg['channelIds']:
                self.channels.pop(int(cid), None)
        elif op == 'status' and msg.get('level', 0) >= 2:
            self.errors.append(str(msg.get('message')))

    def _wait(self, pred, timeout: float):
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                got = pred()
                if got:
                    return got
                left = deadline - time.monotonic()
                if left <= 0:
                    return got
                self._cond.wait(left)

    def channel(self, topic: str, timeout: float = 10.0) -> dict | None:
        """The advertised channel of ``topic`` (waits for its advertisement)."""
        return self._wait(lambda: next((c for c in self.channels.values()
                                        if c['topic'] == topic), None), timeout)

    def topics(self) -> set[str]:
        with self._cond:
            return {c['topic'] for c in self.channels.values()}

    def subscribe(self, topic: str, timeout: float = 10.0) -> int:
        """Subscribe to ``topic``'s channel; returns the subscription id."""
        ch = self.channel(topic, timeout)
        if ch is None:
            raise AssertionError(f'{topic} is not advertised (have {sorted(self.topics())})')
        sid = next(self._ids)
        self.ws.send(json.dumps({'op': 'subscribe',
                                 'subscriptions': [{'id': sid, 'channelId': ch['id']}]}))
        return sid

    def unsubscribe(self, sid: int) -> None:
        self.ws.send(json.dumps({'op': 'unsubscribe', 'subscriptionIds': [sid]}))

    def received(self, sid: int) -> list[tuple[int, bytes]]:
        with self._cond:
            return list(self.messages.get(sid, []))

    def wait_messages(self, sid: int, n: int, timeout: float) -> list[tuple[int, bytes]]:
        """Wait until ``n`` messages arrived on ``sid``; returns what arrived."""
        self._wait(lambda: len(self.messages.get(sid, [])) >= n, timeout)
        return self.received(sid)

    def close(self) -> None:
        self.ws.close()
        self._thread.join(5.0)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def schema_types(channel: dict):
    """A rosbags type store holding the types of a ``ros2msg`` channel's schema text (the
    message definition and each ``MSG: pkg/Type`` section after its ``=`` line), the way a
    generic reader such as Foxglove decodes the channel without the ROS packages."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    text = channel['schema']
    name, sections, types = channel['schemaName'], [], {}
    for part in text.split('=' * 80 + '\n'):
        if part.startswith('MSG: '):
            head, _, body = part.partition('\n')
            sections.append((head[len('MSG: '):].strip(), body))
        else:
            sections.append((name, part))
    for type_name, body in sections:
        pkg, _, cls = type_name.rpartition('/')
        full = type_name if '/msg/' in type_name else f'{pkg}/msg/{cls}'
        types.update(get_types_from_msg(body, full))
    store.register(types)
    return store
