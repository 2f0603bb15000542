//! Signed messages (issue 14 item 3): every `BevFeature` and `AgentState` an agent
//! sends can carry an Ed25519 signature (RFC 8032, `ed25519-dalek`) by that agent's
//! key, so a receiver holding the agents' public keys (the fusion node's trust
//! store) fuses only what they really sent.
//!
//! **What is signed.** The message with its `signature` field empty, as plain
//! little-endian CDR with its 4-byte encapsulation header ([`crate::cdr::encode`]'s
//! bytes), is hashed with SHA-512; the signature is plain Ed25519 over
//!
//! ```text
//! "v2xpnp_msgs signature v1\0" || type name ("v2xpnp_msgs/msg/BevFeature") || "\0" || SHA-512(CDR)
//! ```
//!
//! so every field is covered (the header stamp, `agent_id`, `sequence`, the pose,
//! the grid, the payload) and a signature of one type is no signature of another.
//! Any Ed25519 library with SHA-512 can sign and check it (Python: `hashlib` and
//! `cryptography`'s `Ed25519PrivateKey`). Hashing streams the CDR encoding into
//! SHA-512 (no copy of the payload); verification is `verify_strict` (no
//! malleable signatures, no weak keys).
//!
//! **Keys.** A secret key is the 32-byte Ed25519 seed, a public key the 32-byte
//! compressed point, both written as 64 hex digits ([`SecretKey::from_hex`],
//! [`PublicKey::from_hex`]). A key file ([`SecretKey::read_file`]) holds the
//! secret key's hex on one line, with `#` comment lines allowed; `v2xpnp keygen`
//! writes one (mode 0600).
//!
//! What this module does not decide: who is allowed (the trust store), and what is
//! fresh (the receiver compares `sequence` and the stamp with the last message it
//! accepted from the agent: `v2xpnp_nodes::fusion`).
//!
//! ```
//! use v2xpnp_msgs::auth::{self, SecretKey};
//! use v2xpnp_msgs::v2xpnp_msgs::AgentState;
//!
//! let key = SecretKey::from_seed([7; 32]);
//! let mut state = AgentState { agent_id: "cav1".into(), sequence: 3, ..Default::default() };
//! auth::sign(&mut state, &key)?;
//! assert_eq!(state.signature.len(), auth::SIGNATURE_LEN);
//! auth::verify(&mut state, &key.public_key())?;
//! state.sequence = 4; // tampered
//! assert!(auth::verify(&mut state, &key.public_key()).is_err());
//! # Ok::<(), auth::AuthError>(())
//! ```

use std::fmt;
use std::path::Path;

use ed25519_dalek::{Signature, Signer, SigningKey, VerifyingKey};
use sha2::{Digest, Sha512};

use crate::cdr::CDR_LE;
use crate::v2xpnp_msgs::{AgentState, BevFeature};
use crate::RosMessage;

/// Bytes of an Ed25519 signature.
pub const SIGNATURE_LEN: usize = 64;

/// Bytes of a key (secret seed or public point).
pub const KEY_LEN: usize = 32;

/// What the signed bytes start with (then the type name, a NUL and the digest).
pub const DOMAIN: &[u8] = b"v2xpnp_msgs signature v1\0";

/// Why a message cannot be signed or does not verify, or a key does not parse.
#[derive(Debug, thiserror::Error)]
pub enum AuthError {
    /// The message carries no signature (an unsigned sender, or a recording made
    /// before signatures).
    #[error("unsigned (no signature)")]
    Unsigned,
    /// The signature field does not have the 64 bytes of an Ed25519 signature.
    #[error("signature of {len} bytes (Ed25519: {SIGNATURE_LEN})")]
    SignatureLength {
        /// Bytes found.
        len: usize,
    },
    /// The signature is not the key's over this message (forged, tampered with,
    /// or signed by another key).
    #[error("signature does not verify with the key")]
    BadSignature,
    /// The message cannot be encoded to CDR (for hashing).
    #[error(transparent)]
    Encode(#[from] crate::CdrError),
    /// A key is not 64 hex digits of a valid key.
    #[error("{what}: {why}")]
    BadKey {
        /// Which key (`public key`, `secret key in FILE`).
        what: String,
        /// What is wrong with it.
        why: String,
    },
    /// A key file cannot be read.
    #[error("cannot read key file {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// A message type that carries a signature by its sender (`agent_id`).
pub trait Signed: RosMessage {
    /// The sender, whose key signs.
    fn agent_id(&self) -> &str;
    /// The sender's counter, for freshness.
    fn sequence(&self) -> u32;
    /// `header.stamp` in ns, for freshness.
    fn stamp_ns(&self) -> i64;
    /// The signature field.
    fn signature(&self) -> &[u8];
    /// The signature field, to set or take it.
    fn signature_mut(&mut self) -> &mut Vec<u8>;
}

macro_rules! signed {
    ($t:ty) => {
        impl Signed for $t {
            fn agent_id(&self) -> &str {
                &self.agent_id
            }
            fn sequence(&self) -> u32 {
                self.sequence
            }
            fn stamp_ns(&self) -> i64 {
                self.header.stamp.as_nanos()
            }
            fn signature(&self) -> &[u8] {
                &self.signature
            }
            fn signature_mut(&mut self) -> &mut Vec<u8> {
                &mut self.signature
            }
        }
    };
}
signed!(BevFeature);
signed!(AgentState);

/// SHA-512 of `msg`'s CDR encoding with its signature empty (the signature is put
/// back before returning; `&mut` only for that).
///
/// # Errors
///
/// [`AuthError::Encode`] when the message cannot be encoded.
pub fn digest<T: Signed>(msg: &mut T) -> Result<[u8; 64], AuthError> {
    let signature = std::mem::take(msg.signature_mut());
    let mut hasher = Sha512::new();
    hasher.update(CDR_LE);
    let encoded = cdr_encoding::to_writer::<T, byteorder::LittleEndian, _>(&mut hasher, msg);
    *msg.signature_mut() = signature;
    encoded.map_err(|source| crate::CdrError::Encode {
        type_name: T::TYPE_NAME,
        source,
    })?;
    Ok(hasher.finalize().into())
}

/// The bytes Ed25519 signs for a message of type `T` whose [`digest`] is `digest`.
pub fn signed_bytes<T: RosMessage>(digest: &[u8; 64]) -> Vec<u8> {
    let mut out = Vec::with_capacity(DOMAIN.len() + T::TYPE_NAME.len() + 1 + digest.len());
    out.extend_from_slice(DOMAIN);
    out.extend_from_slice(T::TYPE_NAME.as_bytes());
    out.push(0);
    out.extend_from_slice(digest);
    out
}

/// Signs `msg` with `key`: sets its `signature` (whatever it held is replaced).
///
/// # Errors
///
/// [`AuthError::Encode`] when the message cannot be encoded.
pub fn sign<T: Signed>(msg: &mut T, key: &SecretKey) -> Result<(), AuthError> {
    let d = digest(msg)?;
    let sig = key.0.sign(&signed_bytes::<T>(&d));
    *msg.signature_mut() = sig.to_bytes().to_vec();
    Ok(())
}

/// Checks `msg`'s signature with the sender's public key `key` (the message is
/// left as it was; `&mut` only to hash it without its signature). The length is
/// checked before anything is hashed, so an unsigned or malformed message costs
/// nothing.
///
/// # Errors
///
/// [`AuthError::Unsigned`], [`AuthError::SignatureLength`],
/// [`AuthError::BadSignature`] or [`AuthError::Encode`].
pub fn verify<T: Signed>(msg: &mut T, key: &PublicKey) -> Result<(), AuthError> {
    let sig = match msg.signature().len() {
        0 => return Err(AuthError::Unsigned),
        SIGNATURE_LEN => {
            let mut b = [0u8; SIGNATURE_LEN];
            b.copy_from_slice(msg.signature());
            Signature::from_bytes(&b)
        }
        len => return Err(AuthError::SignatureLength { len }),
    };
    let d = digest(msg)?;
    key.0
        .verify_strict(&signed_bytes::<T>(&d), &sig)
        .map_err(|_| AuthError::BadSignature)
}

/// An agent's secret (signing) key.
#[derive(Clone)]
pub struct SecretKey(SigningKey);

impl fmt::Debug for SecretKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "SecretKey(public {})", self.public_key())
    }
}

impl SecretKey {
    /// The key of a 32-byte seed (from a key file, or fresh random bytes).
    pub fn from_seed(seed: [u8; KEY_LEN]) -> Self {
        Self(SigningKey::from_bytes(&seed))
    }

    /// The key of 64 hex digits.
    ///
    /// # Errors
    ///
    /// [`AuthError::BadKey`] naming `what`.
    pub fn from_hex(hex: &str, what: &str) -> Result<Self, AuthError> {
        Ok(Self::from_seed(parse_hex(hex, what)?))
    }

    /// The seed as 64 hex digits (what a key file holds).
    pub fn to_hex(&self) -> String {
        to_hex(&self.0.to_bytes())
    }

    /// Its public key.
    pub fn public_key(&self) -> PublicKey {
        PublicKey(self.0.verifying_key())
    }

    /// Reads a key file: one line of 64 hex digits, `#` comment lines and blank
    /// lines allowed.
    ///
    /// # Errors
    ///
    /// [`AuthError::Read`], or [`AuthError::BadKey`] naming the file.
    pub fn read_file(path: &Path) -> Result<Self, AuthError> {
        let text = std::fs::read_to_string(path).map_err(|source| AuthError::Read {
            path: path.display().to_string(),
            source,
        })?;
        let what = format!("secret key in {}", path.display());
        let mut lines = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'));
        match (lines.next(), lines.next()) {
            (Some(hex), None) => Self::from_hex(hex, &what),
            (None, _) => Err(AuthError::BadKey {
                what,
                why: "no key line (64 hex digits)".into(),
            }),
            (Some(_), Some(_)) => Err(AuthError::BadKey {
                what,
                why: "more than one key line".into(),
            }),
        }
    }
}

/// An agent's public (verifying) key.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct PublicKey(VerifyingKey);

impl fmt::Debug for PublicKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "PublicKey({self})")
    }
}

impl fmt::Display for PublicKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&to_hex(self.0.as_bytes()))
    }
}

impl PublicKey {
    /// The key of 64 hex digits (a compressed Edwards point, not a weak one).
    ///
    /// # Errors
    ///
    /// [`AuthError::BadKey`] naming `what`.
    pub fn from_hex(hex: &str, what: &str) -> Result<Self, AuthError> {
        let bytes = parse_hex(hex, what)?;
        let key = VerifyingKey::from_bytes(&bytes).map_err(|_| AuthError::BadKey {
            what: what.into(),
            why: "not a valid Ed25519 public key".into(),
        })?;
        if key.is_weak() {
            return Err(AuthError::BadKey {
                what: what.into(),
                why: "a weak (small-order) Ed25519 key".into(),
            });
        }
        Ok(Self(key))
    }
}

fn to_hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn parse_hex(hex: &str, what: &str) -> Result<[u8; KEY_LEN], AuthError> {
    let bad = |why: String| AuthError::BadKey {
        what: what.into(),
        why,
    };
    let hex = hex.trim();
    if hex.len() != 2 * KEY_LEN {
        return Err(bad(format!(
            "{} characters, expected {} hex digits",
            hex.len(),
            2 * KEY_LEN
        )));
    }
    let mut out = [0u8; KEY_LEN];
    for (i, o) in out.iter_mut().enumerate() {
        *o = hex
            .get(2 * i..2 * i + 2)
            .and_then(|d| u8::from_str_radix(d, 16).ok())
            .ok_or_else(|| bad(format!("not hex at character {}", 2 * i + 1)))?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use crate::builtin_interfaces::Time;
    use crate::feature::{encode, Codec, Dtype, Shape};
    use crate::geometry_msgs::Pose;
    use crate::std_msgs::Header;

    fn feature() -> BevFeature {
        let mut msg = BevFeature {
            header: Header::new(Time::from_nanos(5_000_000_000), "cav2/base_link"),
            agent_id: "cav2".into(),
            agent_index: 2,
            sequence: 9,
            model_id: "lite".into(),
            x_min_m: -4.0,
            x_max_m: 4.0,
            y_min_m: -2.0,
            y_max_m: 2.0,
            resolution_m: 1.0,
            channels_full: 4,
            history_frames: 1,
            frame_stamps: vec![Time::from_nanos(5_000_000_000)],
            frame_poses: vec![Pose::default()],
            ..Default::default()
        };
        let shape = Shape {
            frames: 1,
            channels: 2,
            height: 4,
            width: 8,
        };
        let values: Vec<f32> = (0..shape.len()).map(|i| i as f32 * 0.25).collect();
        encode(&mut msg, shape, &values, Dtype::F16, Codec::Lz4).unwrap();
        msg
    }

    #[test]
    fn sign_verify_round_trip_through_cdr() {
        let key = SecretKey::from_seed([1; 32]);
        let mut msg = feature();
        sign(&mut msg, &key).unwrap();
        assert_eq!(msg.signature.len(), SIGNATURE_LEN);
        // What a receiver gets: the CDR bytes, decoded.
        let mut got: BevFeature = crate::cdr::decode(&crate::cdr::encode(&msg).unwrap()).unwrap();
        verify(&mut got, &key.public_key()).unwrap();
        assert_eq!(got, msg, "verify leaves the message as it was");
        // Deterministic (Ed25519): the same message, the same signature.
        let mut again = feature();
        sign(&mut again, &key).unwrap();
        assert_eq!(again.signature, msg.signature);
        // The state too.
        let mut state = AgentState {
            header: Header::new(Time::from_nanos(5), "map"),
            agent_id: "cav2".into(),
            sequence: 9,
            ..Default::default()
        };
        sign(&mut state, &key).unwrap();
        verify(&mut state, &key.public_key()).unwrap();
    }

    #[test]
    fn tampered_messages_do_not_verify() {
        let key = SecretKey::from_seed([1; 32]);
        let public = key.public_key();
        let mut signed = feature();
        sign(&mut signed, &key).unwrap();
        type Tamper<'a> = (&'a str, &'a dyn Fn(&mut BevFeature));
        let tamper: [Tamper; 6] = [
            ("payload byte", &|m| m.payload[10] ^= 1),
            ("sequence", &|m| m.sequence += 1),
            ("stamp", &|m| m.header.stamp.nanosec += 1),
            ("agent_id", &|m| m.agent_id = "cav3".into()),
            ("pose", &|m| m.pose.position.x += 0.001),
            ("signature bit", &|m| m.signature[0] ^= 1),
        ];
        for (what, f) in tamper {
            let mut m = signed.clone();
            f(&mut m);
            assert!(
                matches!(verify(&mut m, &public), Err(AuthError::BadSignature)),
                "{what}"
            );
        }
    }

    #[test]
    fn wrong_key_unsigned_and_short_signatures_are_refused() {
        let key = SecretKey::from_seed([1; 32]);
        let other = SecretKey::from_seed([2; 32]);
        let mut msg = feature();
        assert!(matches!(
            verify(&mut msg, &key.public_key()),
            Err(AuthError::Unsigned)
        ));
        sign(&mut msg, &other).unwrap();
        assert!(matches!(
            verify(&mut msg, &key.public_key()),
            Err(AuthError::BadSignature)
        ));
        msg.signature.truncate(63);
        assert!(matches!(
            verify(&mut msg, &other.public_key()),
            Err(AuthError::SignatureLength { len: 63 })
        ));
        // A feature's signature is no state's: the type name is signed.
        let mut state = AgentState {
            agent_id: "cav2".into(),
            ..Default::default()
        };
        sign(&mut state, &key).unwrap();
        let d = digest(&mut state).unwrap();
        let sig: [u8; 64] = state.signature.clone().try_into().unwrap();
        let as_feature = signed_bytes::<BevFeature>(&d);
        assert!(key
            .public_key()
            .0
            .verify_strict(&as_feature, &Signature::from_bytes(&sig))
            .is_err());
    }

    #[test]
    fn digest_is_sha512_of_the_cdr_bytes_without_signature() {
        let mut msg = feature();
        let mut unsigned = msg.clone();
        sign(&mut msg, &SecretKey::from_seed([3; 32])).unwrap();
        unsigned.signature.clear();
        let bytes = crate::cdr::encode(&unsigned).unwrap();
        let want: [u8; 64] = Sha512::digest(&bytes).into();
        assert_eq!(digest(&mut msg).unwrap(), want);
    }

    #[test]
    fn keys_round_trip_as_hex_and_bad_ones_are_named() {
        let key = SecretKey::from_seed([0xab; 32]);
        assert_eq!(key.to_hex(), "ab".repeat(32));
        let back = SecretKey::from_hex(&key.to_hex(), "k").unwrap();
        assert_eq!(back.public_key(), key.public_key());
        let public = key.public_key().to_string();
        assert_eq!(PublicKey::from_hex(&public, "k").unwrap(), key.public_key());
        let err = PublicKey::from_hex("abc", "public key of cav1").unwrap_err();
        assert_eq!(
            err.to_string(),
            "public key of cav1: 3 characters, expected 64 hex digits"
        );
        let err = PublicKey::from_hex(&"zz".repeat(32), "k").unwrap_err();
        assert_eq!(err.to_string(), "k: not hex at character 1");
        // The identity point is a valid encoding but a weak key.
        let mut identity = [0u8; 32];
        identity[0] = 1;
        let err = PublicKey::from_hex(&to_hex(&identity), "k").unwrap_err();
        assert!(err.to_string().contains("weak"), "{err}");
    }

    #[test]
    fn key_files_hold_one_hex_line_and_comments() {
        let dir = std::env::temp_dir().join(format!("v2xpnp-auth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cav1.key");
        let key = SecretKey::from_seed([5; 32]);
        std::fs::write(&path, format!("# cav1\n\n{}\n", key.to_hex())).unwrap();
        let read = SecretKey::read_file(&path).unwrap();
        assert_eq!(read.public_key(), key.public_key());
        std::fs::write(&path, format!("{0}\n{0}\n", key.to_hex())).unwrap();
        let err = SecretKey::read_file(&path).unwrap_err().to_string();
        assert!(err.contains("cav1.key: more than one key line"), "{err}");
        std::fs::write(&path, "# nothing\n").unwrap();
        let err = SecretKey::read_file(&path).unwrap_err().to_string();
        assert!(err.contains("no key line"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn recordings_made_before_signatures_decode_as_unsigned() {
        // A BevFeature's CDR without its trailing signature length (what an older
        // recorder wrote) and an AgentState without sequence and signature.
        let msg = feature();
        let bytes = crate::cdr::encode(&msg).unwrap();
        let old = &bytes[..bytes.len() - 4]; // no signature length
        let got: BevFeature = crate::cdr::decode(old).unwrap();
        assert_eq!(got, msg);
        for cut in 1..=3 {
            // Ending inside the old fields still fails.
            let body_end = old.len() - cut - 8;
            assert!(crate::cdr::decode::<BevFeature>(&old[..body_end]).is_err());
        }
        let state = AgentState {
            header: Header::new(Time::from_nanos(5), "map"),
            agent_id: "rsu1".into(),
            agent_index: -1,
            agent_type: 1,
            ..Default::default()
        };
        let bytes = crate::cdr::encode(&state).unwrap();
        let got: AgentState = crate::cdr::decode(&bytes[..bytes.len() - 8]).unwrap();
        assert_eq!(got, state);
        // A signed message decodes whole; cutting its signature short fails.
        let mut signed = feature();
        sign(&mut signed, &SecretKey::from_seed([1; 32])).unwrap();
        let bytes = crate::cdr::encode(&signed).unwrap();
        assert_eq!(crate::cdr::decode::<BevFeature>(&bytes).unwrap(), signed);
        assert!(crate::cdr::decode::<BevFeature>(&bytes[..bytes.len() - 1]).is_err());
    }
}
