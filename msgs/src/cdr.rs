//! CDR encoding exactly as ros2-client (RustDDS) writes it.
//!
//! A buffer is the 4-byte encapsulation header (`00 01 00 00` for plain CDR,
//! little-endian) followed by the body; alignment is counted from the end of the
//! header, 64-bit values are 8-byte aligned, strings carry a u32 length that includes
//! the NUL, sequences a u32 count, and nothing pads the end. The body codec is
//! `cdr-encoding`, the crate RustDDS itself uses, so the bytes are the same.

use byteorder::{BigEndian, LittleEndian};

use crate::RosMessage;

/// Encapsulation header of plain CDR, little-endian (what we write).
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// Encapsulation header of plain CDR, big-endian (accepted on read).
pub const CDR_BE: [u8; 4] = [0x00, 0x00, 0x00, 0x00];

/// What can go wrong encoding or decoding CDR.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// Fewer than the 4 bytes of the encapsulation header.
    #[error(
        "{type_name}: CDR buffer of {len} bytes is shorter than the 4-byte encapsulation header"
    )]
    TooShort {
        /// Message type.
        type_name: &'static str,
        /// Bytes received.
        len: usize,
    },
    /// An encapsulation other than plain CDR (XCDR1) in either byte order.
    #[error(
        "{type_name}: unsupported CDR encapsulation {kind:02x?} (only plain CDR, 00 00 or 00 01)"
    )]
    UnsupportedEncapsulation {
        /// Message type.
        type_name: &'static str,
        /// The two encapsulation kind bytes.
        kind: [u8; 2],
    },
    /// The body does not decode as the type (truncated, bad string, bad bool...).
    #[error("{type_name}: CDR body does not decode: {source}")]
    Decode {
        /// Message type.
        type_name: &'static str,
        /// The codec's error.
        source: cdr_encoding::Error,
    },
    /// Bytes left over after the message: the type does not match the data.
    #[error("{type_name}: {extra} bytes left after the message (the data is not this type)")]
    TrailingBytes {
        /// Message type.
        type_name: &'static str,
        /// Bytes left over, beyond at most 3 of alignment padding.
        extra: usize,
    },
    /// The value cannot be encoded (for example a sequence longer than u32).
    #[error("{type_name}: cannot encode: {source}")]
    Encode {
        /// Message type.
        type_name: &'static str,
        /// The codec's error.
        source: cdr_encoding::Error,
    },
}

/// Encodes `msg` as little-endian plain CDR with its encapsulation header.
pub fn encode<T: RosMessage>(msg: &T) -> Result<Vec<u8>, CdrError> {
    let mut buf = Vec::new();
    encode_into(msg, &mut buf)?;
    Ok(buf)
}

/// Like [`encode`], into a reused buffer (cleared first).
pub fn encode_into<T: RosMessage>(msg: &T, buf: &mut Vec<u8>) -> Result<(), CdrError> {
    buf.clear();
    buf.extend_from_slice(&CDR_LE);
    // The serializer counts alignment from its own start, i.e. after the header.
    cdr_encoding::to_writer::<T, LittleEndian, _>(&mut *buf, msg).map_err(|source| {
        CdrError::Encode {
            type_name: T::TYPE_NAME,
            source,
        }
    })
}

/// Decodes a CDR buffer (with its encapsulation header) as `T`.
///
/// Accepts both byte orders and up to 3 trailing bytes of alignment padding (some
/// DDS implementations pad to 4); anything else left over is an error, since it means
/// the buffer holds another type.
///
/// A type that gained trailing fields ([`RosMessage::LEGACY_TAIL_WORDS`]: the
/// signatures of `BevFeature` and `AgentState`) also decodes from a sample written
/// before them, which ends where they start: those fields read as zero and empty
/// (an unsigned message). Such a sample is tried as one with the missing words
/// appended (zeros, after the alignment padding the first missing word needs) once
/// the plain decoding runs out of bytes; a sample that ends anywhere else still
/// fails, and so does one cut inside its last field.
pub fn decode<T: RosMessage>(bytes: &[u8]) -> Result<T, CdrError> {
    let err = match decode_exact::<T>(bytes, 3) {
        Err(
            e @ CdrError::Decode {
                source: cdr_encoding::Error::Eof,
                ..
            },
        ) if T::LEGACY_TAIL_WORDS > 0 => e,
        other => return other,
    };
    // Only the tail missing: append it, its first word aligned to 4 in the body,
    // and every appended byte must be used.
    // The alignment bytes are 0xff: if the old fields took any of them as data
    // (the sample ended inside its last field, not where the tail starts), they
    // come back as data when the message is encoded again, not as zero padding.
    let body_len = bytes.len() - 4;
    let pad = (4 - body_len % 4) % 4;
    let full = bytes.len() + pad + 4 * T::LEGACY_TAIL_WORDS;
    let mut padded = Vec::with_capacity(full);
    padded.extend_from_slice(bytes);
    padded.resize(bytes.len() + pad, 0xff);
    padded.resize(full, 0);
    let Ok(msg) = decode_exact::<T>(&padded, 0) else {
        return Err(err);
    };
    if pad > 0 {
        let again = encode(&msg)?;
        let padding = again.get(bytes.len()..bytes.len() + pad);
        if padding.is_none_or(|p| p.iter().any(|b| *b != 0)) {
            return Err(err);
        }
    }
    Ok(msg)
}

/// Decodes with at most `max_extra` bytes left over.
fn decode_exact<T: RosMessage>(bytes: &[u8], max_extra: usize) -> Result<T, CdrError> {
    let type_name = T::TYPE_NAME;
    if bytes.len() < 4 {
        return Err(CdrError::TooShort {
            type_name,
            len: bytes.len(),
        });
    }
    let body = &bytes[4..];
    let decoded = match [bytes[0], bytes[1]] {
        [0x00, 0x01] => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        [0x00, 0x00] => cdr_encoding::from_bytes::<T, BigEndian>(body),
        kind => return Err(CdrError::UnsupportedEncapsulation { type_name, kind }),
    };
    let (msg, used) = decoded.map_err(|source| CdrError::Decode { type_name, source })?;
    let extra = body.len().saturating_sub(used);
    if extra > max_extra {
        return Err(CdrError::TrailingBytes { type_name, extra });
    }
    Ok(msg)
}
