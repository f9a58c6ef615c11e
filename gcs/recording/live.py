"""Live view: the recorder's Foxglove channels served over the Foxglove WebSocket protocol.

``gcs run --live`` / ``gcs fly --live`` hand a :class:`LiveView` to the
:class:`~gcs.recording.recorder.FlightRecorder`; every message written on a
non-MAVLink JSON channel (``/tf``, poses, references, locations,
``/scene``, ``/log``, coordinator state, tracking errors) — and, with
``mavlink=True``, the decoded MAVLink channels too — is also published to
the connected Foxglove clients with the same topic, schema name, JSON
schema and log time. Open Foxglove, "Open connection", Foxglove WebSocket,
``ws://127.0.0.1:8765``, then import ``foxglove/formation-layout.json``.

Uses the optional ``foxglove-sdk`` package (``pip install formation-sitl[live]``).
The server runs on the SDK's own threads; :meth:`LiveView.publish` does not
block on slow clients (the SDK drops the backlog beyond its buffer).
"""

from __future__ import annotations

import threading
from collections.abc import Mapping

from clikit.errors import UserError


class LiveView:
    """A Foxglove WebSocket server on ``host:port`` (``port=0``: any free port; see :attr:`port`)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, name: str = "formation-sitl", mavlink: bool = False):
        try:
            import foxglove
        except ImportError as exc:
            raise UserError("live view needs the foxglove-sdk package: pip install 'foxglove-sdk>=0.8'") from exc
        self._fg = foxglove
        self.mavlink = bool(mavlink)
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context)
        except Exception as exc:  # the SDK raises its own error types for bind failures
            raise UserError(f"cannot start the live view on {host}:{port}: {exc}") from exc
        self._channels: dict[str, object] = {}
        self._lock = threading.Lock()
        self._closed = False

    @property
    def port(self) -> int:
        """The TCP port the server listens on."""
        return int(self._server.port)

    def publish(
        self,
        topic: str,
        schema_name: str,
        schema_json: bytes,
        data: bytes,
        log_time_ns: int,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        """Publish one JSON message (already encoded) on ``topic``; the channel is advertised on first use."""
        with self._lock:
            if self._closed:
                return
            channel = self._channels.get(topic)
            if channel is None:
                schema = self._fg.Schema(name=schema_name, encoding="jsonschema", data=bytes(schema_json))
                channel = self._fg.Channel(
                    topic, schema=schema, message_encoding="json", context=self._context, metadata=dict(metadata or {})
                )
                self._channels[topic] = channel
        channel.log(data, log_time=int(log_time_ns))

    def close(self) -> None:
        """Stop the server (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
