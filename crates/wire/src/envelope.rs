//! The envelope of every variable message: a 12-byte header followed by a bincode 2 body.
//!
//! | bytes | field |
//! |---|---|
//! | 0..4 | magic `CGFM` |
//! | 4..6 | schema id, u16 little-endian (one per message type, see [`Message::SCHEMA_ID`]) |
//! | 6..8 | schema version, u16 little-endian |
//! | 8..12 | body length in bytes, u32 little-endian |
//! | 12.. | bincode 2 body (`config::standard()`, at most [`MAX_BODY_BYTES`]) |
//!
//! The header lives inside the bytes (not in a transport header) so the same bytes are
//! valid over shared memory, a socket, a file or an in-memory channel. Files that are not
//! messages (checkpoints) use the same envelope through [`encode_as`] / [`decode_as`]
//! with schema ids from [`FILE_SCHEMA_IDS`], which no [`Message`] uses.

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::Channel;

/// Bytes before the body.
pub const HEADER_BYTES: usize = 12;
/// Largest body a decoder accepts; also bounds what garbage length prefixes inside the
/// body can make the decoder allocate.
pub const MAX_BODY_BYTES: usize = 16 << 20;
const MAGIC: [u8; 4] = *b"CGFM";

type Config = bincode::config::Configuration<
    bincode::config::LittleEndian,
    bincode::config::Varint,
    bincode::config::Limit<MAX_BODY_BYTES>,
>;

fn bincode_config() -> Config {
    bincode::config::standard().with_limit::<MAX_BODY_BYTES>()
}

/// A variable-size message with a stable schema id and version.
pub trait Message: Serialize + DeserializeOwned {
    /// The channel this message travels on.
    const CHANNEL: Channel;
    /// Unique per message type across the project (see `schema_ids_are_unique`).
    const SCHEMA_ID: u16;
    /// Bump whenever the serialized shape changes; old readers then refuse new bytes.
    const VERSION: u16;
}

/// Why bytes could not be turned into a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("message truncated: {len} bytes, the header alone needs {HEADER_BYTES}")]
    TruncatedHeader { len: usize },
    #[error("not a cgfm message (bad magic {found:02x?})")]
    BadMagic { found: [u8; 4] },
    #[error("wrong schema: expected id {expected}, found {found}")]
    WrongSchema { expected: u16, found: u16 },
    #[error("wrong schema version for id {schema_id}: expected {expected}, found {found}")]
    WrongVersion {
        schema_id: u16,
        expected: u16,
        found: u16,
    },
    #[error("body length {declared} does not match the {available} bytes after the header")]
    LengthMismatch { declared: usize, available: usize },
    #[error("body of {len} bytes exceeds the limit of {MAX_BODY_BYTES}")]
    TooLarge { len: usize },
    #[error("malformed body: {reason}")]
    MalformedBody { reason: String },
    #[error("body has {unused} unused trailing bytes")]
    TrailingBytes { unused: usize },
}

/// Why a message could not be encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("cannot encode message: {reason}")]
    Serialize { reason: String },
    #[error("encoded body of {len} bytes exceeds the limit of {MAX_BODY_BYTES}")]
    TooLarge { len: usize },
}

/// Schema ids of files in the envelope (e.g. checkpoints), never of a [`Message`].
pub const FILE_SCHEMA_IDS: std::ops::RangeInclusive<u16> = 0x8000..=0xffff;

/// Header and body of `message` as one byte vector.
pub fn encode<M: Message>(message: &M) -> Result<Vec<u8>, EncodeError> {
    encode_as(M::SCHEMA_ID, M::VERSION, message)
}

/// [`encode`] for a value that is not a [`Message`] (a file), under `schema_id` and `version`.
pub fn encode_as<T: Serialize>(
    schema_id: u16,
    version: u16,
    value: &T,
) -> Result<Vec<u8>, EncodeError> {
    let body = bincode::serde::encode_to_vec(value, bincode_config()).map_err(|error| {
        EncodeError::Serialize {
            reason: error.to_string(),
        }
    })?;
    if body.len() > MAX_BODY_BYTES {
        return Err(EncodeError::TooLarge { len: body.len() });
    }
    let body_len =
        u32::try_from(body.len()).map_err(|_| EncodeError::TooLarge { len: body.len() })?;
    let mut bytes = Vec::with_capacity(HEADER_BYTES + body.len());
    bytes.extend_from_slice(&MAGIC);
    bytes.extend_from_slice(&schema_id.to_le_bytes());
    bytes.extend_from_slice(&version.to_le_bytes());
    bytes.extend_from_slice(&body_len.to_le_bytes());
    bytes.extend_from_slice(&body);
    Ok(bytes)
}

/// The header fields of an envelope, checked for magic and length only.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EnvelopeHeader {
    pub schema_id: u16,
    pub version: u16,
    pub body_len: usize,
}

/// Reads the header without decoding the body (e.g. to route by schema id).
pub fn peek_header(bytes: &[u8]) -> Result<EnvelopeHeader, DecodeError> {
    let Some((header, body)) = bytes.split_first_chunk::<HEADER_BYTES>() else {
        return Err(DecodeError::TruncatedHeader { len: bytes.len() });
    };
    let [m0, m1, m2, m3, s0, s1, v0, v1, l0, l1, l2, l3] = *header;
    let magic = [m0, m1, m2, m3];
    if magic != MAGIC {
        return Err(DecodeError::BadMagic { found: magic });
    }
    let body_len = u32::from_le_bytes([l0, l1, l2, l3]) as usize;
    if body_len > MAX_BODY_BYTES {
        return Err(DecodeError::TooLarge { len: body_len });
    }
    if body_len != body.len() {
        return Err(DecodeError::LengthMismatch {
            declared: body_len,
            available: body.len(),
        });
    }
    Ok(EnvelopeHeader {
        schema_id: u16::from_le_bytes([s0, s1]),
        version: u16::from_le_bytes([v0, v1]),
        body_len,
    })
}

/// Decodes one message; total over all inputs.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    decode_as(M::SCHEMA_ID, M::VERSION, bytes)
}

/// [`decode`] for a value that is not a [`Message`], expected under `schema_id` and `version`.
pub fn decode_as<T: DeserializeOwned>(
    schema_id: u16,
    version: u16,
    bytes: &[u8],
) -> Result<T, DecodeError> {
    let header = peek_header(bytes)?;
    if header.schema_id != schema_id {
        return Err(DecodeError::WrongSchema {
            expected: schema_id,
            found: header.schema_id,
        });
    }
    if header.version != version {
        return Err(DecodeError::WrongVersion {
            schema_id,
            expected: version,
            found: header.version,
        });
    }
    let body = &bytes[HEADER_BYTES..];
    let (message, used) = bincode::serde::decode_from_slice::<T, _>(body, bincode_config())
        .map_err(|error| DecodeError::MalformedBody {
            reason: error.to_string(),
        })?;
    if used != body.len() {
        return Err(DecodeError::TrailingBytes {
            unused: body.len() - used,
        });
    }
    Ok(message)
}
