"""The live sink: the run's topics served over Foxglove's WebSocket protocol on loopback.

Built on the official ``foxglove-sdk`` (its WebSocket server speaks the ``foxglove.sdk.v1``
subprotocol to Foxglove's "Open connection" dialog).  ``RunLogWriter`` hands every message it
writes to the file to this sink as well, already encoded, so the live view and the file hold the
same messages with the same timestamps.  The loop's rows (50 Hz ticks, 10 Hz planner steps) are
buffered and handed over together once per planner period (``RunLogWriter.sync``), so the view
lags the run by at most 0.1 s; single messages (shapes, region changes) go at once.  The server
has a context of its own, so two runs in one process (tests, sweeps) never mix their channels.

Messages are sent only to clients subscribed to a channel at that moment; the robot's and the
ground's shapes are therefore re-sent now and then by the loop (see ``experiment.py``), so a
viewer that connects mid-run still draws them.  Topics written once or only on a change (the
reference path at t = 0, ``/terrain/region``) would never reach such a viewer: when a client
subscribes to a channel, the channel's newest message is sent again with the next message the
run logs (within one planner period), at its own log time.  The other subscribers get that
copy too: a second copy of the newest message, which changes nothing they show.
"""

from __future__ import annotations

import threading
from typing import Any

LOOPBACK = "127.0.0.1"
# Messages the server buffers for each viewer before it drops the oldest (the SDK's default is 1024):
# a run sends some 340 a second (six topics at the 50 Hz control rate, four at the planner's 10 Hz),
# so the default lost data once a viewer lagged ~3 s (a busy laptop's browser; in one suite run, a
# viewer that got poses but none of the 1 s scene updates); 16384 holds ~45 s of lag.
BACKLOG = 16384
STOP_WAIT_S = 2.0  # the longest the run's end waits for the live server to stop (LiveSink.close)


def port_taken(port: int) -> str | None:
    """Why ``port`` cannot be served on loopback now, or None (bound with SO_REUSEADDR as the
    server binds, so a port a past run left in TIME_WAIT is not refused)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((LOOPBACK, port))
        except OSError as exc:
            return f"{LOOPBACK}:{port} is taken ({exc.strerror})"
    return None


class LiveError(RuntimeError):
    """The live server could not start (the port is taken, or foxglove-sdk is missing)."""


def _subscriptions() -> Any:
    """The server's listener: ``.new`` holds the ids of channels a client has just subscribed to
    (appended on the SDK's thread, taken on the run's). A subclass of the SDK's ServerListener:
    the server calls every callback of the protocol (on_unsubscribe when a viewer leaves)."""
    from foxglove.websocket import ServerListener

    class Subscriptions(ServerListener):
        def __init__(self) -> None:
            self.new: list[int] = []

        def on_subscribe(self, client: Any, channel: Any) -> None:
            self.new.append(int(channel.id))

    return Subscriptions()


# The SDK's send/receive loop logs each message it could not send to a viewer that has gone (its
# tab closed, its process killed) at ERROR: tens of lines on the run's console for what is no
# error of the run, logged on the SDK's threads even after the run has closed its sink. The
# server's own INFO lines ("Unregistered client") still say that the viewer left.
_POLLER_LOGGER = "foxglove.websocket.connected_client.poller"
_VIEWER_GONE = ("Broken pipe", "Connection reset", "without closing handshake")


def _viewer_gone(record) -> bool:
    """A logging filter: False (dropped) for the SDK's lines about a viewer that has gone."""
    return not any(s in record.getMessage() for s in _VIEWER_GONE)


def _quiet_gone_viewers() -> None:
    import logging

    poller = logging.getLogger(_POLLER_LOGGER)
    if _viewer_gone not in poller.filters:
        poller.addFilter(_viewer_gone)


class LiveSink:
    """A Foxglove WebSocket server for one run; ``port=0`` takes any free port (see ``.port``)."""

    def __init__(self, port: int = 8765, host: str = LOOPBACK, name: str = "sphere-track") -> None:
        try:
            import foxglove
        except ImportError as exc:  # a dependency; only a broken install lacks it
            raise LiveError(f"live view needs the foxglove-sdk package ({exc})") from None
        _quiet_gone_viewers()
        self._fx = foxglove
        self._ctx = foxglove.Context()
        self._subscriptions = _subscriptions()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=int(port), context=self._ctx,
                                                 server_listener=self._subscriptions,
                                                 message_backlog_size=BACKLOG)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types for bind failures
            raise LiveError(f"cannot serve the live view on {host}:{port} ({exc})") from None
        self.host = host
        self.port = int(self._server.port)
        self._channels: list[Any] = []
        self._by_id: dict[int, Any] = {}  # channel id -> channel
        self._newest: dict[Any, tuple[bytes, int]] = {}  # channel -> its newest message, log time

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def add_channel(self, topic: str, schema_name: str, schema_data: bytes) -> Any:
        schema = self._fx.Schema(name=schema_name, encoding="jsonschema", data=schema_data)
        channel = self._fx.Channel(topic, schema=schema, message_encoding="json", context=self._ctx)
        self._channels.append(channel)
        self._by_id[int(channel.id())] = channel
        return channel

    def log(self, channel: Any, data: bytes, log_time_ns: int) -> None:
        if self._subscriptions.new:
            self._resend_newest()
        channel.log(data, log_time=log_time_ns)
        self._newest[channel] = (data, log_time_ns)

    def _resend_newest(self) -> None:
        """The newest message of each channel a client subscribed to since the last call."""
        new = self._subscriptions.new
        while new:
            channel = self._by_id.get(new.pop())
            last = self._newest.get(channel)
            if last is not None:
                channel.log(last[0], log_time=last[1])

    def close(self) -> None:
        """Close the channels and stop the server, waiting at most ``STOP_WAIT_S``: the SDK's
        ``stop`` returned only after ~47 s with a client subscribed that had stopped reading (a
        frozen tab, a suspended laptop), and held the run's end (metrics.json) as long.
        A stop still waiting then finishes on a daemon thread, or ends with the process."""
        for ch in self._channels:
            ch.close()
        self._channels.clear()
        self._by_id.clear()
        self._newest.clear()
        server, self._server = self._server, None
        if server is not None:
            stopping = threading.Thread(target=server.stop, name="live-stop", daemon=True)
            stopping.start()
            stopping.join(STOP_WAIT_S)
