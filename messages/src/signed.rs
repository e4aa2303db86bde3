//! The sealed envelope every Zenoh message travels in (the gate-integrity contract): who
//! produced it, that producer's run and sequence number, when it was sent, the message's
//! wire bytes, and the producer's Ed25519 signature over all of it bound to the room and the
//! key expression. A consumer holds only public keys ([`Trust`]) and admits a message only
//! if its producer may publish on that key, the signature holds, and it is newer than all
//! it has admitted from that producer on that key ([`Freshness`]). Nothing refused changes
//! what the consumer knew.
//!
//! Layout (little-endian): `u16` wire version, `u8` producer length, producer, `u64` run id,
//! `u64` sequence number, `i64` sent (CLOCK_REALTIME ns), `u32` body length, body (the
//! message as [`crate::encode`] makes it), 64-byte signature over
//! `DOMAIN | room | key expression | every byte before the signature` (each of the first
//! three prefixed by its `u32` length).

use std::collections::{HashMap, VecDeque};

use ed25519_dalek::{Signature, Signer as _, SigningKey, Verifier as _, VerifyingKey};

use crate::auth::SecretKey;
use crate::names::Room;
use crate::wire::{Message, WIRE_VERSION, WireError, decode};

const DOMAIN: &[u8] = b"eyegate/sealed/v1";
const SIGNATURE_BYTES: usize = 64;
/// Largest sealed payload of any kind (a preview JPEG is the largest message).
pub const MAX_SEALED_BYTES: usize = 72 * 1024;
/// A producer's new run is admitted only if sent within this of the consumer's clock.
pub const NEW_RUN_WINDOW_NS: i64 = 2_000_000_000;
/// Superseded runs remembered per stream: a message of one is a replay.
const RETIRED_RUNS: usize = 32;

/// Why an input was refused. Every variant is counted and treated as a bad input.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum InputError {
    #[error("{bytes} bytes, over the limit of {limit}")]
    Oversized { bytes: usize, limit: usize },
    #[error("not a sealed message ({0})")]
    Unsealed(&'static str),
    #[error("wire version {found}, this build speaks {WIRE_VERSION}")]
    WrongVersion { found: u16 },
    #[error("from {producer:?}, who is not in the room's trust file")]
    UnknownProducer { producer: String },
    #[error("{producer:?} may not publish on {key}")]
    NotPermitted { producer: String, key: String },
    #[error("the signature is not {producer:?}'s")]
    BadSignature { producer: String },
    #[error("from {producer:?}: {detail} (a replay)")]
    Replayed { producer: String, detail: String },
    #[error("from {producer:?}: a new run sent {age_ms:.0} ms from this clock")]
    StaleRun { producer: String, age_ms: f64 },
    #[error("{0}")]
    Body(#[from] WireError),
    #[error("{what} out of bounds: {detail}")]
    OutOfBounds { what: &'static str, detail: String },
    #[error("this process holds no trust file: it can verify nothing")]
    NoTrust,
    #[error("signed by {producer:?} but speaks for {claimed:?}")]
    Impersonation { producer: String, claimed: String },
}

/// A producer's private key, its name and this run's id and counters.
pub struct Signer {
    producer: String,
    room: Room,
    key: SigningKey,
    run_id: u64,
}

impl std::fmt::Debug for Signer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Signer({} in {}, run {:016x})",
            self.producer, self.room, self.run_id
        )
    }
}

impl Signer {
    /// `run_id` is random per process start (see [`Signer::new_run`]).
    pub fn new(producer: &str, room: Room, secret: &SecretKey, run_id: u64) -> Signer {
        Signer {
            producer: producer.to_owned(),
            room,
            key: SigningKey::from_bytes(secret.as_bytes()),
            run_id,
        }
    }

    /// A signer with a fresh random run id.
    pub fn new_run(producer: &str, room: Room, secret: &SecretKey) -> std::io::Result<Signer> {
        let bytes = crate::auth::random_bytes()?;
        let run_id = u64::from_le_bytes([
            bytes[0], bytes[1], bytes[2], bytes[3], bytes[4], bytes[5], bytes[6], bytes[7],
        ]);
        Ok(Signer::new(producer, room, secret, run_id))
    }

    pub fn producer(&self) -> &str {
        &self.producer
    }

    pub fn run_id(&self) -> u64 {
        self.run_id
    }

    pub fn public_key(&self) -> [u8; 32] {
        self.key.verifying_key().to_bytes()
    }

    /// Seals a message's wire bytes for `key_expr`.
    pub fn seal(&self, key_expr: &str, seq: u64, sent_ns: i64, body: &[u8]) -> Vec<u8> {
        let producer = self.producer.as_bytes();
        let mut out =
            Vec::with_capacity(2 + 1 + producer.len() + 28 + body.len() + SIGNATURE_BYTES);
        out.extend_from_slice(&WIRE_VERSION.to_le_bytes());
        // Node names are at most 48 bytes (names.rs).
        out.push(producer.len().min(255) as u8);
        out.extend_from_slice(&producer[..producer.len().min(255)]);
        out.extend_from_slice(&self.run_id.to_le_bytes());
        out.extend_from_slice(&seq.to_le_bytes());
        out.extend_from_slice(&sent_ns.to_le_bytes());
        out.extend_from_slice(&(body.len() as u32).to_le_bytes());
        out.extend_from_slice(body);
        let signature = self.key.sign(&signed_bytes(&self.room, key_expr, &out));
        out.extend_from_slice(&signature.to_bytes());
        out
    }
}

fn signed_bytes(room: &Room, key_expr: &str, sealed: &[u8]) -> Vec<u8> {
    let mut message = Vec::with_capacity(DOMAIN.len() + 64 + key_expr.len() + sealed.len());
    for part in [DOMAIN, room.as_str().as_bytes(), key_expr.as_bytes()] {
        message.extend_from_slice(&(part.len() as u32).to_le_bytes());
        message.extend_from_slice(part);
    }
    message.extend_from_slice(sealed);
    message
}

/// A sealed message taken apart; nothing in it is trusted until [`Trust::verify`] says so.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Opened<'a> {
    pub producer: &'a str,
    pub run_id: u64,
    pub seq: u64,
    pub sent_ns: i64,
    /// The message's wire bytes.
    pub body: &'a [u8],
    signed_len: usize,
    signature: [u8; SIGNATURE_BYTES],
}

/// Takes a sealed payload apart without checking the signature (the recorder keeps what
/// it was sent; the player reads the body back). Oversized and malformed payloads fail.
pub fn open(payload: &[u8]) -> Result<Opened<'_>, InputError> {
    if payload.len() > MAX_SEALED_BYTES {
        return Err(InputError::Oversized {
            bytes: payload.len(),
            limit: MAX_SEALED_BYTES,
        });
    }
    let mut cursor = Cursor {
        bytes: payload,
        at: 0,
    };
    let version = u16::from_le_bytes(cursor.array::<2>()?);
    if version != WIRE_VERSION {
        return Err(InputError::WrongVersion { found: version });
    }
    let producer_len = cursor.array::<1>()?[0] as usize;
    let producer = std::str::from_utf8(cursor.take(producer_len)?)
        .map_err(|_| InputError::Unsealed("producer is not UTF-8"))?;
    let run_id = u64::from_le_bytes(cursor.array::<8>()?);
    let seq = u64::from_le_bytes(cursor.array::<8>()?);
    let sent_ns = i64::from_le_bytes(cursor.array::<8>()?);
    let body_len = u32::from_le_bytes(cursor.array::<4>()?) as usize;
    let body = cursor.take(body_len)?;
    let signed_len = cursor.at;
    let signature = cursor.array::<SIGNATURE_BYTES>()?;
    if cursor.at != payload.len() {
        return Err(InputError::Unsealed("trailing bytes"));
    }
    Ok(Opened {
        producer,
        run_id,
        seq,
        sent_ns,
        body,
        signed_len,
        signature,
    })
}

struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], InputError> {
        let part = self
            .bytes
            .get(self.at..self.at.saturating_add(n))
            .ok_or(InputError::Unsealed("truncated"))?;
        self.at += n;
        Ok(part)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], InputError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }
}

/// One producer of the room's trust file.
#[derive(Clone, Debug)]
pub struct Producer {
    pub name: String,
    pub role: Role,
    pub key: VerifyingKey,
    /// Keys below `eyegate/<room>/` it may publish on (`gaze`, `health/solver`, ...).
    pub publishes: Vec<String>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    Node,
    Operator,
}

/// The room's public keys: who may publish on which key.
#[derive(Clone, Debug)]
pub struct Trust {
    room: Room,
    producers: HashMap<String, Producer>,
}

#[derive(Debug, thiserror::Error)]
pub enum TrustError {
    #[error("{file}: {detail}")]
    File { file: String, detail: String },
}

#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct TrustFile {
    room: String,
    #[serde(default, rename = "producer")]
    producers: Vec<TrustEntry>,
}

#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct TrustEntry {
    name: String,
    role: Role,
    public_key: String,
    publishes: Vec<String>,
}

impl Trust {
    pub fn new(room: Room) -> Trust {
        Trust {
            room,
            producers: HashMap::new(),
        }
    }

    pub fn room(&self) -> &Room {
        &self.room
    }

    pub fn add(&mut self, name: &str, role: Role, public_key: [u8; 32], publishes: Vec<String>) {
        // A public key from the generator is always a valid point; a bad one verifies nothing.
        if let Ok(key) = VerifyingKey::from_bytes(&public_key) {
            self.producers.insert(
                name.to_owned(),
                Producer {
                    name: name.to_owned(),
                    role,
                    key,
                    publishes,
                },
            );
        }
    }

    /// Keeps only the producers `keep` says (the beam interface keeps the arbiter alone).
    pub fn retain(&mut self, keep: impl Fn(&Producer) -> bool) {
        self.producers.retain(|_, p| keep(p));
    }

    pub fn producer(&self, name: &str) -> Option<&Producer> {
        self.producers.get(name)
    }

    pub fn producers(&self) -> impl Iterator<Item = &Producer> {
        self.producers.values()
    }

    /// Whether `name` is an operator of the room with this public key.
    pub fn is_operator_key(&self, name: &str, public_key: &[u8; 32]) -> bool {
        self.producers
            .get(name)
            .is_some_and(|p| p.role == Role::Operator && p.key.as_bytes() == public_key)
    }

    pub fn parse(text: &str, file: &str) -> Result<Trust, TrustError> {
        let error = |detail: String| TrustError::File {
            file: file.to_owned(),
            detail,
        };
        let parsed: TrustFile = toml::from_str(text).map_err(|e| error(e.to_string()))?;
        let room = Room::new(&parsed.room).map_err(|e| error(e.to_string()))?;
        let mut trust = Trust::new(room);
        for entry in parsed.producers {
            let key = crate::auth::parse_hex32(&entry.public_key)
                .ok_or_else(|| error(format!("{}: public_key is not 64 hex digits", entry.name)))?;
            VerifyingKey::from_bytes(&key)
                .map_err(|_| error(format!("{}: public_key is not an Ed25519 key", entry.name)))?;
            if trust.producers.contains_key(&entry.name) {
                return Err(error(format!("{} is listed twice", entry.name)));
            }
            trust.add(&entry.name, entry.role, key, entry.publishes);
        }
        Ok(trust)
    }

    pub fn load(path: &std::path::Path) -> Result<Trust, TrustError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| TrustError::File {
            file: file.clone(),
            detail: e.to_string(),
        })?;
        Trust::parse(&text, &file)
    }

    /// The trust file's text, producers in name order.
    pub fn to_toml(&self) -> String {
        let mut producers: Vec<&Producer> = self.producers.values().collect();
        producers.sort_by(|a, b| a.name.cmp(&b.name));
        let file = TrustFile {
            room: self.room.to_string(),
            producers: producers
                .into_iter()
                .map(|p| TrustEntry {
                    name: p.name.clone(),
                    role: p.role,
                    public_key: crate::auth::to_hex(p.key.as_bytes()),
                    publishes: p.publishes.clone(),
                })
                .collect(),
        };
        let body = toml::to_string(&file).unwrap_or_default();
        format!(
            "# The room's trust file: each producer's public key and the keys it may publish\n\
             # on (below eyegate/<room>/). Public: every consumer holds it.\n{body}"
        )
    }

    /// Opens and verifies a sealed payload received on `key_expr`: the producer is known,
    /// may publish there, and signed it. Freshness is the consumer's ([`Freshness`]).
    pub fn verify<'a>(&self, key_expr: &str, payload: &'a [u8]) -> Result<Opened<'a>, InputError> {
        let opened = open(payload)?;
        let producer =
            self.producers
                .get(opened.producer)
                .ok_or_else(|| InputError::UnknownProducer {
                    producer: opened.producer.to_owned(),
                })?;
        let prefix_len = "eyegate/".len() + self.room.as_str().len() + 1;
        let permitted = key_expr
            .strip_prefix("eyegate/")
            .and_then(|k| k.strip_prefix(self.room.as_str()))
            .and_then(|k| k.strip_prefix('/'))
            .is_some_and(|rest| producer.publishes.iter().any(|p| p == rest));
        if !permitted || key_expr.len() < prefix_len {
            return Err(InputError::NotPermitted {
                producer: opened.producer.to_owned(),
                key: key_expr.to_owned(),
            });
        }
        let message = signed_bytes(&self.room, key_expr, &payload[..opened.signed_len]);
        producer
            .key
            .verify(&message, &Signature::from_bytes(&opened.signature))
            .map_err(|_| InputError::BadSignature {
                producer: opened.producer.to_owned(),
            })?;
        Ok(opened)
    }

    /// Verifies, admits by freshness and decodes: the whole path of one input.
    pub fn accept<M: Message>(
        &self,
        freshness: &mut Freshness,
        key_expr: &str,
        payload: &[u8],
        now_real_ns: i64,
    ) -> Result<Accepted<M>, InputError> {
        if payload.len() > M::MAX_BYTES {
            return Err(InputError::Oversized {
                bytes: payload.len(),
                limit: M::MAX_BYTES,
            });
        }
        let opened = self.verify(key_expr, payload)?;
        let message: M = decode(opened.body)?;
        message.check_bounds()?;
        if let Some(claimed) = message.claimed_producer()
            && claimed != opened.producer
        {
            return Err(InputError::Impersonation {
                producer: opened.producer.to_owned(),
                claimed: claimed.to_owned(),
            });
        }
        // Last: only a message that is in every other way acceptable moves the mark.
        freshness.admit(key_expr, &opened, now_real_ns)?;
        Ok(Accepted {
            producer: opened.producer.to_owned(),
            run_id: opened.run_id,
            message,
        })
    }
}

/// A verified, fresh and decoded input.
#[derive(Clone, Debug, PartialEq)]
pub struct Accepted<M> {
    pub producer: String,
    pub run_id: u64,
    pub message: M,
}

#[derive(Clone, Debug)]
struct Stream {
    run_id: u64,
    seq: u64,
    sent_ns: i64,
    retired: VecDeque<u64>,
}

/// A consumer's high-water marks, per producer and key: a message older than or equal to
/// the newest admitted one, or from a superseded run, is a replay. Only admitted messages
/// move a mark.
#[derive(Clone, Debug, Default)]
pub struct Freshness {
    streams: HashMap<(String, String), Stream>,
}

impl Freshness {
    pub fn new() -> Freshness {
        Freshness::default()
    }

    /// The run id last admitted from `producer` on any key.
    pub fn run_of(&self, producer: &str) -> Option<u64> {
        self.streams
            .iter()
            .filter(|((p, _), _)| p == producer)
            .max_by_key(|(_, s)| s.sent_ns)
            .map(|(_, s)| s.run_id)
    }

    pub fn admit(
        &mut self,
        key_expr: &str,
        opened: &Opened<'_>,
        now_real_ns: i64,
    ) -> Result<(), InputError> {
        let replay = |detail: String| InputError::Replayed {
            producer: opened.producer.to_owned(),
            detail,
        };
        let new_run_ok = || {
            let age = now_real_ns - opened.sent_ns;
            if age.abs() > NEW_RUN_WINDOW_NS {
                Err(InputError::StaleRun {
                    producer: opened.producer.to_owned(),
                    age_ms: age as f64 / 1e6,
                })
            } else {
                Ok(())
            }
        };
        let id = (opened.producer.to_owned(), key_expr.to_owned());
        match self.streams.get_mut(&id) {
            None => {
                new_run_ok()?;
                self.streams.insert(
                    id,
                    Stream {
                        run_id: opened.run_id,
                        seq: opened.seq,
                        sent_ns: opened.sent_ns,
                        retired: VecDeque::new(),
                    },
                );
            }
            Some(stream) if stream.run_id == opened.run_id => {
                if opened.seq <= stream.seq {
                    return Err(replay(format!(
                        "sequence number {} not after {}",
                        opened.seq, stream.seq
                    )));
                }
                stream.seq = opened.seq;
                stream.sent_ns = opened.sent_ns;
            }
            Some(stream) => {
                if stream.retired.contains(&opened.run_id) {
                    return Err(replay(format!("run {:016x} is over", opened.run_id)));
                }
                if opened.sent_ns <= stream.sent_ns {
                    return Err(replay(format!(
                        "a run sent before the newest admitted message ({:.1} ms earlier)",
                        (stream.sent_ns - opened.sent_ns) as f64 / 1e6
                    )));
                }
                new_run_ok()?;
                stream.retired.push_back(stream.run_id);
                if stream.retired.len() > RETIRED_RUNS {
                    stream.retired.pop_front();
                }
                stream.run_id = opened.run_id;
                stream.seq = opened.seq;
                stream.sent_ns = opened.sent_ns;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Bounded, Health, HealthState};

    const S: i64 = 1_000_000_000;

    fn room() -> Room {
        Room::new("room1").unwrap()
    }

    fn signer(name: &str, seed: u8) -> Signer {
        Signer::new(
            name,
            room(),
            &SecretKey::from_bytes([seed; 32]),
            seed as u64,
        )
    }

    fn trust() -> Trust {
        let mut t = Trust::new(room());
        t.add(
            "solver",
            Role::Node,
            signer("solver", 1).public_key(),
            vec!["gaze".into(), "health/solver".into()],
        );
        t
    }

    fn health(node: &str) -> Vec<u8> {
        crate::encode(&Health {
            node: node.into(),
            produced_ns: 0,
            state: HealthState::Ok,
            rate_hz: 1.0,
            skipped_frames: 0,
            latency_p50_ns: 0,
            latency_max_ns: 0,
            detail: String::new(),
        })
    }

    const KEY: &str = "eyegate/room1/health/solver";

    #[test]
    fn a_sealed_message_verifies_and_any_change_breaks_it() {
        let t = trust();
        let sealed = signer("solver", 1).seal(KEY, 1, 10, &health("solver"));
        let mut f = Freshness::new();
        let got = t.accept::<Health>(&mut f, KEY, &sealed, 10).unwrap();
        assert_eq!(got.producer, "solver");
        for i in 0..sealed.len() {
            let mut bad = sealed.clone();
            bad[i] ^= 0x40;
            assert!(
                t.accept::<Health>(&mut Freshness::new(), KEY, &bad, 10)
                    .is_err(),
                "byte {i} altered"
            );
        }
        // Another key, another room, another key expression.
        let forged = signer("solver", 2).seal(KEY, 2, 10, &health("solver"));
        assert!(matches!(
            t.accept::<Health>(&mut f, KEY, &forged, 10),
            Err(InputError::BadSignature { .. })
        ));
        let other_room = Trust {
            room: Room::new("room2").unwrap(),
            ..trust()
        };
        let moved = "eyegate/room2/health/solver";
        assert!(other_room.verify(moved, &sealed).is_err());
        assert!(matches!(
            t.verify("eyegate/room1/gaze", &sealed),
            Err(InputError::BadSignature { .. })
        ));
    }

    #[test]
    fn unknown_unpermitted_oversized_and_impersonating_messages_are_refused() {
        let t = trust();
        let mut f = Freshness::new();
        let stranger = signer("mallory", 9).seal(KEY, 1, 0, &health("solver"));
        assert!(matches!(
            t.accept::<Health>(&mut f, KEY, &stranger, 0),
            Err(InputError::UnknownProducer { .. })
        ));
        let key = "eyegate/room1/health/arbiter";
        let elsewhere = signer("solver", 1).seal(key, 1, 0, &health("arbiter"));
        assert!(matches!(
            t.accept::<Health>(&mut f, key, &elsewhere, 0),
            Err(InputError::NotPermitted { .. })
        ));
        let claims = signer("solver", 1).seal(KEY, 1, 0, &health("arbiter"));
        assert!(matches!(
            t.accept::<Health>(&mut f, KEY, &claims, 0),
            Err(InputError::Impersonation { .. })
        ));
        let big = vec![0u8; Health::MAX_BYTES + 1];
        let garbage = [WIRE_VERSION.to_le_bytes().as_slice(), &[0xff]].concat();
        assert!(matches!(
            t.accept::<Health>(&mut f, KEY, &big, 0),
            Err(InputError::Oversized { .. })
        ));
        assert!(matches!(
            t.accept::<Health>(&mut f, KEY, &garbage, 0),
            Err(InputError::Unsealed(_))
        ));
    }

    #[test]
    fn replays_and_superseded_runs_never_move_the_mark() {
        let t = trust();
        let mut f = Freshness::new();
        let s = signer("solver", 1);
        let first = s.seal(KEY, 5, 100, &health("solver"));
        t.accept::<Health>(&mut f, KEY, &first, 100).unwrap();
        assert!(matches!(
            t.accept::<Health>(&mut f, KEY, &first, 100),
            Err(InputError::Replayed { .. })
        ));
        let older = s.seal(KEY, 4, 99, &health("solver"));
        assert!(t.accept::<Health>(&mut f, KEY, &older, 100).is_err());
        t.accept::<Health>(&mut f, KEY, &s.seal(KEY, 6, 101, &health("solver")), 101)
            .unwrap();
        // A restart: a new run id, sent later: admitted; the old run is over.
        let restarted = Signer::new("solver", room(), &SecretKey::from_bytes([1; 32]), 77);
        t.accept::<Health>(
            &mut f,
            KEY,
            &restarted.seal(KEY, 1, 200, &health("solver")),
            200,
        )
        .unwrap();
        let late = s.seal(KEY, 7, 300, &health("solver"));
        assert!(matches!(
            t.accept::<Health>(&mut f, KEY, &late, 300),
            Err(InputError::Replayed { .. })
        ));
        // A run from long ago, never seen: too old for a new run.
        let ancient = Signer::new("solver", room(), &SecretKey::from_bytes([1; 32]), 78);
        let mut g = Freshness::new();
        assert!(matches!(
            t.accept::<Health>(
                &mut g,
                KEY,
                &ancient.seal(KEY, 1, 0, &health("solver")),
                10 * S
            ),
            Err(InputError::StaleRun { .. })
        ));
        // A new run sent before what was admitted is a replay, whatever its id.
        assert!(
            t.accept::<Health>(
                &mut f,
                KEY,
                &ancient.seal(KEY, 9, 150, &health("solver")),
                300
            )
            .is_err()
        );
        t.accept::<Health>(
            &mut f,
            KEY,
            &restarted.seal(KEY, 2, 301, &health("solver")),
            301,
        )
        .unwrap();
    }

    #[test]
    fn the_trust_file_round_trips() {
        let t = trust();
        let text = t.to_toml();
        let back = Trust::parse(&text, "trust.toml").unwrap();
        assert_eq!(
            back.producer("solver").unwrap().publishes,
            vec!["gaze", "health/solver"]
        );
        assert!(Trust::parse("room = \"r\"\n[[producer]]\nname = \"a\"\nrole = \"node\"\npublic_key = \"00\"\npublishes = []\n", "t").is_err());
    }
}
