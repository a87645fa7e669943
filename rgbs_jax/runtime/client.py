"""Client of the policy server (`python -m rgbs_jax.runtime.serve`): websocket + msgpack.

Needs only `websockets`, `msgpack` and `numpy` (no JAX): this file imports nothing else, so it
can be copied alone to the robot computer. The wire format is openpi's (`openpi_client`'s
`msgpack_numpy` and `WebsocketClientPolicy`), so openpi's client talks to the server as well:

    connect          -> the server sends its metadata (a msgpack map: task, cameras, image sizes,
                        joint and tactile node names, horizons, control rate, arm unit, ...)
    send observation -> receive the action chunk (a map) or, on an error, a text frame with it

Arrays travel as maps {"__ndarray__": True, "data": bytes, "dtype": str, "shape": [...]}.

    from rgbs_jax.runtime.client import PolicyClient
    client = PolicyClient("ws://robot-gpu:8000")
    client.reset()                               # the next observation starts an episode
    out = client.infer({"images": {"front": rgb_u8, "side": rgb_u8}, "arm": arm6_deg,
                        "hand": leap16, "tactile": readings44, "timestamp": t})
    out["arm"], out["hand"], out["timestamps"]   # (n, 6) in the server's arm unit, (n, 16), (n,)

An observation is what `RuntimePolicy.act` takes (docs/deploy.md), plus two optional entries:
"reset": True clears the server's observation history for this connection (the episode's first
observation), and "key": uint32 (2,) threefry key data samples with that key instead of the
connection's own advancing one. Each connection has its own history and key (seeded by the
server's --seed), so a connection replays what an in-process `RuntimePolicy` with that seed does.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Mapping
from typing import Any

import msgpack
import numpy as np


# -- wire format (openpi_client.msgpack_numpy's) -----------------------------------------------
def _pack_default(obj):
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in ("V", "O", "c"):
        raise ValueError(f"arrays of dtype {obj.dtype} cannot be sent")
    if isinstance(obj, np.ndarray):
        return {
            b"__ndarray__": True,
            b"data": np.ascontiguousarray(obj).tobytes(),
            b"dtype": obj.dtype.str,
            b"shape": obj.shape,
        }
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def _unpack_hook(obj):
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


packb = functools.partial(msgpack.packb, default=_pack_default)
unpackb = functools.partial(msgpack.unpackb, object_hook=_unpack_hook)


class ServerError(RuntimeError):
    """The server refused an observation or failed; the message is its text frame."""


class PolicyClient:
    """A synchronous connection to the policy server.

    Args:
      uri: "ws://host:port" (or "host:port").
      timeout: seconds to wait for the server to come up (it may still be loading the artifact).
    """

    def __init__(self, uri: str, timeout: float = 60.0):
        import websockets.sync.client  # pylint: disable=import-outside-toplevel

        self.uri = uri if uri.startswith("ws") else f"ws://{uri}"
        deadline = time.monotonic() + timeout
        while True:
            try:
                # entered as a context (websockets >= 17.1 warns on a bare connect); `close` exits
                self._ws = websockets.sync.client.connect(self.uri, compression=None, max_size=None).__enter__()
                break
            except (ConnectionRefusedError, OSError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self.metadata = unpackb(self._ws.recv())
        self._reset_next = False

    def reset(self) -> None:
        """The next observation starts a new episode (the server clears this connection's history)."""
        self._reset_next = True

    def infer(self, observation: Mapping[str, Any]) -> dict:
        """Sends one observation, returns the action chunk: {"arm" (n, 6), "hand" (n, 16),
        "q" (n, 22) model convention, "actions" (n, 22) = [arm, hand], "timestamps" (n,),
        "server_timing": {"infer_ms", ...}}. Raises `ServerError` with the server's message."""
        obs = dict(observation)
        if self._reset_next:
            obs["reset"] = True
        self._ws.send(packb(obs))
        self._reset_next = False
        reply = self._ws.recv()
        if isinstance(reply, str):
            raise ServerError(reply)
        return unpackb(reply)

    def close(self) -> None:
        self._ws.close()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
