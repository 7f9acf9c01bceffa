"""Type stubs of the native module (crates/py/src/lib.rs)."""

from typing import Any, TypedDict

HEADER_BYTES: int
MAX_BODY_BYTES: int

class DecodeError(ValueError):
    """Bytes that are not a valid message of the expected type; the text names the type
    and the problem (bad magic, wrong schema, wrong version, truncated, malformed)."""

class EncodeError(ValueError):
    """A Python value that does not fit the message type; the text names the type and
    the field."""

class MessageTypeInfo(TypedDict):
    schema_id: int
    version: int
    channel: str
    lossless: bool
    queue_len: int
    max_block_ms: int

def decode(data: bytes | bytearray | memoryview, expected: str | None = None) -> tuple[str, Any]:
    """Decodes one enveloped message: ``(type_name, value)``. ``expected`` names the type
    it must be; without it the envelope's schema id chooses. Raises ``DecodeError``."""

def encode(type_name: str, value: Any) -> bytes:
    """The envelope and bincode body of ``value`` as ``type_name``. Raises
    ``EncodeError`` (value does not fit) or ``ValueError`` (unknown type)."""

def message_types() -> dict[str, MessageTypeInfo]:
    """Every wire message type by name."""

class ChannelInfo(TypedDict):
    type_name: str
    lossless: bool
    queue_len: int
    max_block_ms: int

def channels() -> dict[str, ChannelInfo]:
    """Every variable-message channel by name, with the message type it carries."""

def fixed_layouts() -> dict[str, dict[str, Any]]:
    """Sizes, alignments and field offsets of ``RgbdFrame`` and ``OccupancyGrid``."""
