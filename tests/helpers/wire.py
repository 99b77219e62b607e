"""Wire-level helpers of the tests that send what the runtime must reject."""

from __future__ import annotations

import msgspec

from samalm.runtime.messages import VERSION


def with_other_version(payload: bytes, version: int = VERSION + 5) -> bytes:
    """``payload`` (an encoded message) re-encoded with protocol version ``version``.

    Through the message's plain map, not a byte patch of the version field: a patch that
    named the old version's bytes silently sent valid messages once the version changed.
    """
    data = msgspec.msgpack.decode(payload)
    data["v"] = version
    return msgspec.msgpack.encode(data)
