//! The vocabulary of cgfm's channels: the zero-copy layouts (`sensor/rgbd`,
//! `map/occupancy`) and the versioned, bincode-encoded variable messages, one file per
//! channel family. It must not touch iceoryx2 (only `cgfm-bus` does) nor do any I/O.
//!
//! Every channel is described once by a [`Channel`]: its name below the domain prefix and
//! its [`Delivery`] mode. Fixed-layout payloads implement [`FixedPayload`]; variable ones
//! implement [`Message`] and travel inside an [`envelope`] that carries a schema id and a
//! version, so decoding is total: wrong schema, wrong version, truncated or garbage bytes
//! give a [`DecodeError`], never a panic.

pub mod channel;
pub mod control;
pub mod embed;
pub mod envelope;
pub mod field;
pub mod graph;
pub mod launcher;
pub mod map;
pub mod nav;
pub mod perception;
pub mod reason;
pub mod sensor;
pub mod sim;
pub mod status;
pub mod task;

pub use channel::{Channel, Delivery, FixedPayload};
pub use envelope::{
    DecodeError, EncodeError, FILE_SCHEMA_IDS, Message, decode, decode_as, encode, encode_as,
};
