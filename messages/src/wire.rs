//! The one encode/decode pair: a little-endian `u16` wire version, then postcard.

use serde::Serialize;
use serde::de::DeserializeOwned;

/// Bumped on every change to any wire type; a peer with another version is refused.
pub const WIRE_VERSION: u16 = 6;

/// A type that travels over Zenoh. Only the types of this crate implement it.
pub trait Message: Serialize + DeserializeOwned + Bounded {
    /// Short type name for logs and errors.
    const NAME: &'static str;
}

/// What a consumer checks of a decoded message before any work on it: the bounds of its
/// variable-size fields, and the node it claims to speak for (which must be its signer).
pub trait Bounded {
    /// Largest sealed payload of this type.
    const MAX_BYTES: usize = 4096;
    fn check_bounds(&self) -> Result<(), crate::signed::InputError> {
        Ok(())
    }
    fn claimed_producer(&self) -> Option<&str> {
        None
    }
}

/// Names and texts in messages are at most this many bytes.
pub const MAX_TEXT_BYTES: usize = 256;

/// `text` cut to [`MAX_TEXT_BYTES`] at a character boundary: for producers of free text.
pub fn bounded_text(mut text: String) -> String {
    if text.len() > MAX_TEXT_BYTES {
        let mut end = MAX_TEXT_BYTES - 3;
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        text.truncate(end);
        text.push_str("...");
    }
    text
}

/// Refuses a text over [`MAX_TEXT_BYTES`].
pub fn check_text(what: &'static str, text: &str) -> Result<(), crate::signed::InputError> {
    if text.len() > MAX_TEXT_BYTES {
        return Err(crate::signed::InputError::OutOfBounds {
            what,
            detail: format!("{} bytes (at most {MAX_TEXT_BYTES})", text.len()),
        });
    }
    Ok(())
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum WireError {
    #[error("payload of {len} bytes is too short for the wire version")]
    Truncated { len: usize },
    #[error("wire version {found}, this build speaks {WIRE_VERSION}")]
    WrongVersion { found: u16 },
    #[error("{message} does not decode: {source}")]
    Malformed {
        message: &'static str,
        #[source]
        source: postcard::Error,
    },
    #[error("{message} decoded with {extra} trailing bytes")]
    TrailingBytes { message: &'static str, extra: usize },
}

/// Encodes `message` with the wire version in front.
pub fn encode<M: Message>(message: &M) -> Vec<u8> {
    let out = WIRE_VERSION.to_le_bytes().to_vec();
    // Serialising a plain serde struct into a growable Vec cannot fail.
    match postcard::to_extend(message, out) {
        Ok(bytes) => bytes,
        Err(error) => unreachable!("postcard into a Vec failed: {error}"),
    }
}

/// Decodes one message, refusing another wire version, garbage and trailing bytes.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, WireError> {
    let Some((version, body)) = bytes.split_first_chunk::<2>() else {
        return Err(WireError::Truncated { len: bytes.len() });
    };
    let found = u16::from_le_bytes(*version);
    if found != WIRE_VERSION {
        return Err(WireError::WrongVersion { found });
    }
    let (message, rest) =
        postcard::take_from_bytes::<M>(body).map_err(|source| WireError::Malformed {
            message: M::NAME,
            source,
        })?;
    if !rest.is_empty() {
        return Err(WireError::TrailingBytes {
            message: M::NAME,
            extra: rest.len(),
        });
    }
    Ok(message)
}

/// Implements [`Message`] for the wire types of this crate.
macro_rules! wire_message {
    ($($ty:ident),* $(,)?) => {
        $(impl $crate::wire::Message for $ty {
            const NAME: &'static str = stringify!($ty);
        })*
    };
}
pub(crate) use wire_message;
