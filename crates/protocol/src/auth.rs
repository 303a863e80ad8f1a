//! Who sent a message. The fields a message names its sender by (run id,
//! learner id, pid) keep stale processes and other runs out, but any
//! process of the same user can read them; these keys are what such a
//! process cannot have.
//!
//! The launcher draws a secret for each launch, writes it to no file, and
//! derives one key per purpose from it ([`Secret::derive`]); each process it
//! starts gets, on its standard input, only the keys its role needs
//! ([`Keys`]):
//!
//! - a **policy snapshot** is signed by the learner (Ed25519): every
//!   receiver, on any host, checks it against the run's public key, and
//!   none of them can sign one;
//! - **batch requests and batches** carry an HMAC-SHA-256 tag (128 bits)
//!   under the key that replay and learner alone share;
//! - a **stats message** carries a tag under its sender's own key, which
//!   only that process and the launcher hold;
//! - an **episode**, and the replay's **acknowledgement** of it, carry a
//!   tag under the key of that actor's channel, which only the actor and
//!   the replay hold (for an actor behind a link, derived from the join
//!   token: every holder of the token can make it).
//!
//! A piece started by hand gets no keys: it neither tags nor checks, as
//! before keys existed.

use anyhow::{Context, Result, bail};
use ed25519_dalek::Signer;
pub use ed25519_dalek::{SigningKey, VerifyingKey};
use hmac::{Hmac, Mac};
use sha2::{Digest, Sha256};

type HmacSha256 = Hmac<Sha256>;

/// A tag: the first 128 bits of an HMAC-SHA-256.
pub type Tag = [u64; 2];
/// An Ed25519 signature, as the header carries it.
pub type Signature = [u64; 8];

/// What a process reads on its standard input to get its keys.
pub const KEYS_LINE: &str = "hindsight-keys-1";

/// A message header whose every byte is a field's: `repr(C)`, of integers
/// (and arrays of them), without padding.
///
/// # Safety
/// Implement it only for such a type; `messages.rs` pins each one's size
/// to the sum of its fields.
pub unsafe trait Plain: Copy {}

// SAFETY: each is repr(C) of u32/u64/f64 fields and arrays of them, its
// size pinned to the sum of its fields in `messages.rs`'s tests.
unsafe impl Plain for crate::PolicyHeader {}
unsafe impl Plain for crate::BatchRequest {}
unsafe impl Plain for crate::BatchHeader {}
unsafe impl Plain for crate::StatsMsg {}
unsafe impl Plain for crate::EpisodeHeader {}
unsafe impl Plain for crate::InboxAck {}

/// The bytes of a message header, for tagging (the caller zeroes the
/// tag's own field first).
pub fn header_bytes<T: Plain>(h: &T) -> &[u8] {
    // SAFETY: `Plain` types have no padding, so every byte is initialised.
    unsafe { std::slice::from_raw_parts(h as *const T as *const u8, std::mem::size_of::<T>()) }
}

/// The bytes of a payload of floats.
pub fn payload_bytes(p: &[f32]) -> &[u8] {
    // SAFETY: f32 has no padding and u8 no alignment.
    unsafe { std::slice::from_raw_parts(p.as_ptr() as *const u8, std::mem::size_of_val(p)) }
}

/// A header that carries a tag of itself (with the tag 0) and its payload.
pub trait Tagged: Plain {
    fn tag_mut(&mut self) -> &mut Tag;
}

/// Tags `h` and `payload` under `key`.
pub fn tag<H: Tagged>(h: &mut H, payload: &[&[u8]], key: &MacKey) {
    *h.tag_mut() = [0; 2];
    let bare = *h;
    let parts = [&[header_bytes(&bare)][..], payload].concat();
    *h.tag_mut() = key.tag(&parts);
}

/// Whether `h` carries the tag of itself and `payload` under `key`.
pub fn is_tagged<H: Tagged>(h: &H, payload: &[&[u8]], key: &MacKey) -> bool {
    let mut bare = *h;
    let t = *bare.tag_mut();
    *bare.tag_mut() = [0; 2];
    let parts = [&[header_bytes(&bare)][..], payload].concat();
    key.verify(&parts, &t)
}

/// Signs a policy snapshot: its header (with no signature) and payload.
pub fn sign_policy(h: &mut crate::PolicyHeader, payload: &[&[f32]], key: &SigningKey) {
    h.signature = [0; 8];
    let bare = *h;
    let parts: Vec<&[u8]> = std::iter::once(header_bytes(&bare))
        .chain(payload.iter().map(|p| payload_bytes(p)))
        .collect();
    h.signature = sign(key, &parts);
}

/// Whether a snapshot is signed by the holder of the run's policy key.
pub fn policy_signed(h: &crate::PolicyHeader, payload: &[f32], key: &VerifyingKey) -> bool {
    let mut bare = *h;
    bare.signature = [0; 8];
    verify_signature(
        key,
        &[header_bytes(&bare), payload_bytes(payload)],
        &h.signature,
    )
}

/// Fills `b` from the kernel's random source.
pub fn fill_random(b: &mut [u8]) -> Result<()> {
    use std::io::Read;
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(b))
        .context("no randomness (/dev/urandom)")
}

/// A launch's secret: 32 random bytes, held by the launcher only.
pub struct Secret([u8; 32]);

impl Secret {
    pub fn new() -> Result<Secret> {
        let mut b = [0u8; 32];
        fill_random(&mut b).context("no randomness for the run's keys")?;
        Ok(Secret(b))
    }

    /// As a run folder keeps it (`RUN/run-key`, this user's only).
    pub fn to_hex(&self) -> String {
        hex(&self.0)
    }

    pub fn from_hex(text: &str) -> Result<Secret> {
        let b: [u8; 32] = unhex(text.trim())?
            .try_into()
            .map_err(|_| anyhow::anyhow!("a run key is 64 hex digits"))?;
        Ok(Secret(b))
    }

    /// From bytes the caller already holds (a join token, for the keys of
    /// an actor host's processes).
    pub fn from_bytes(b: &[u8]) -> Secret {
        Secret(Sha256::digest(b).into())
    }

    /// The key for one purpose (`"batch"`, `"stats/actor-3"`, …).
    pub fn derive(&self, purpose: &str) -> MacKey {
        let mut m = HmacSha256::new_from_slice(&self.0).expect("HMAC takes any key length");
        m.update(purpose.as_bytes());
        MacKey(m.finalize().into_bytes().into())
    }

    /// The learner's signing key for this launch.
    pub fn policy_signing(&self) -> SigningKey {
        SigningKey::from_bytes(&self.derive("policy").0)
    }
}

/// A key for tags.
#[derive(Clone, PartialEq, Eq)]
pub struct MacKey(pub [u8; 32]);

impl std::fmt::Debug for MacKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("MacKey(..)")
    }
}

impl MacKey {
    fn mac(&self, parts: &[&[u8]]) -> HmacSha256 {
        let mut m = HmacSha256::new_from_slice(&self.0).expect("HMAC takes any key length");
        for p in parts {
            m.update(p);
        }
        m
    }

    /// The tag of `parts`, in order.
    pub fn tag(&self, parts: &[&[u8]]) -> Tag {
        let out = self.mac(parts).finalize().into_bytes();
        [
            u64::from_le_bytes(out[..8].try_into().expect("8 bytes")),
            u64::from_le_bytes(out[8..16].try_into().expect("8 bytes")),
        ]
    }

    /// Whether `tag` is the tag of `parts` (in constant time).
    pub fn verify(&self, parts: &[&[u8]], tag: &Tag) -> bool {
        let mut b = [0u8; 16];
        b[..8].copy_from_slice(&tag[0].to_le_bytes());
        b[8..].copy_from_slice(&tag[1].to_le_bytes());
        self.mac(parts).verify_truncated_left(&b).is_ok()
    }
}

/// SHA-256, which the SHA extensions of current x86 CPUs run at several
/// times SHA-512's speed: a snapshot of 140,000 weights is half a megabyte.
fn digest(parts: &[&[u8]]) -> [u8; 32] {
    let mut h = Sha256::new();
    for p in parts {
        h.update(p);
    }
    h.finalize().into()
}

/// Signs `parts` (the digest of them, in order).
pub fn sign(key: &SigningKey, parts: &[&[u8]]) -> Signature {
    let s = key.sign(&digest(parts)).to_bytes();
    std::array::from_fn(|i| u64::from_le_bytes(s[8 * i..8 * i + 8].try_into().expect("8 bytes")))
}

/// Whether `sig` is the signature of `parts` under `key`.
pub fn verify_signature(key: &VerifyingKey, parts: &[&[u8]], sig: &Signature) -> bool {
    let mut b = [0u8; 64];
    for (i, w) in sig.iter().enumerate() {
        b[8 * i..8 * i + 8].copy_from_slice(&w.to_le_bytes());
    }
    key.verify_strict(&digest(parts), &ed25519_dalek::Signature::from_bytes(&b))
        .is_ok()
}

/// The run's public key for policy snapshots, as `run.policy_key` holds
/// it (64 hex digits).
pub fn public_key_hex(key: &SigningKey) -> String {
    hex(&key.verifying_key().to_bytes())
}

pub fn parse_public_key(text: &str) -> Result<VerifyingKey> {
    let b: [u8; 32] = unhex(text)?
        .try_into()
        .map_err(|_| anyhow::anyhow!("a policy key is 64 hex digits"))?;
    VerifyingKey::from_bytes(&b).map_err(|e| anyhow::anyhow!("not a policy key: {e}"))
}

static KEYS: std::sync::OnceLock<Keys> = std::sync::OnceLock::new();

/// Makes `keys` this process's keys, once, at its start.
pub fn install(keys: Keys) {
    let _ = KEYS.set(keys);
}

/// This process's keys: none for a piece started by hand.
pub fn keys() -> &'static Keys {
    KEYS.get_or_init(Keys::default)
}

/// The keys one process holds.
#[derive(Default)]
pub struct Keys {
    /// The learner's only.
    pub policy_signing: Option<SigningKey>,
    /// Replay's and the learner's.
    pub batch: Option<MacKey>,
    /// This process's own, for its stats messages.
    pub stats: Option<MacKey>,
    /// An actor's: its channel's, for its episodes and their acknowledgements.
    pub channel: Option<MacKey>,
    /// The replay's: every actor's channel key, by actor id.
    pub channels: Vec<(u32, MacKey)>,
}

impl Keys {
    /// The line a process reads on its standard input.
    pub fn to_line(&self) -> String {
        let mut line = KEYS_LINE.to_string();
        if let Some(k) = &self.policy_signing {
            line += &format!(" policy_signing={}", hex(&k.to_bytes()));
        }
        if let Some(k) = &self.batch {
            line += &format!(" batch={}", hex(&k.0));
        }
        if let Some(k) = &self.stats {
            line += &format!(" stats={}", hex(&k.0));
        }
        if let Some(k) = &self.channel {
            line += &format!(" channel={}", hex(&k.0));
        }
        for (id, k) in &self.channels {
            line += &format!(" channel.{id}={}", hex(&k.0));
        }
        line + "\n"
    }

    /// The key of actor `id`'s channel, as the replay holds it.
    pub fn channel_of(&self, id: u32) -> Option<&MacKey> {
        self.channels.iter().find(|(i, _)| *i == id).map(|(_, k)| k)
    }

    pub fn from_line(line: &str) -> Result<Keys> {
        let mut words = line.split_whitespace();
        if words.next() != Some(KEYS_LINE) {
            bail!("standard input holds no keys ({KEYS_LINE} …)");
        }
        let mut keys = Keys::default();
        for w in words {
            let (name, value) = w.split_once('=').context("a key is NAME=HEX")?;
            let b: [u8; 32] = unhex(value)?
                .try_into()
                .map_err(|_| anyhow::anyhow!("key {name} is not 32 bytes"))?;
            match name {
                "policy_signing" => keys.policy_signing = Some(SigningKey::from_bytes(&b)),
                "batch" => keys.batch = Some(MacKey(b)),
                "stats" => keys.stats = Some(MacKey(b)),
                "channel" => keys.channel = Some(MacKey(b)),
                _ => match name.strip_prefix("channel.").map(str::parse::<u32>) {
                    Some(Ok(id)) => keys.channels.push((id, MacKey(b))),
                    _ => bail!("unknown key {name:?}"),
                },
            }
        }
        Ok(keys)
    }

    /// Reads the keys from standard input (one line), as the launcher hands
    /// them to every process it starts.
    pub fn from_stdin() -> Result<Keys> {
        let mut line = String::new();
        std::io::stdin()
            .read_line(&mut line)
            .context("cannot read the keys on standard input")?;
        Keys::from_line(&line)
    }
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn unhex(s: &str) -> Result<Vec<u8>> {
    if !s.len().is_multiple_of(2) || !s.bytes().all(|c| c.is_ascii_hexdigit()) {
        bail!("not hex digits");
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).context("not hex digits"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tag_fits_its_parts_and_key_only() {
        let s = Secret::from_bytes(b"run");
        let k = s.derive("batch");
        let t = k.tag(&[b"head", b"payload"]);
        assert!(k.verify(&[b"head", b"payload"], &t));
        assert!(!k.verify(&[b"head", b"payloaD"], &t));
        assert!(!s.derive("stats/learner").verify(&[b"head", b"payload"], &t));
        assert!(!k.verify(&[b"head", b"payload"], &[t[0], t[1] ^ 1]));
        assert_ne!(s.derive("a").0, Secret::from_bytes(b"other").derive("a").0);
    }

    #[test]
    fn a_signature_checks_with_the_public_key_and_not_after_a_change() {
        let key = Secret::from_bytes(b"run").policy_signing();
        let public = parse_public_key(&public_key_hex(&key)).unwrap();
        let sig = sign(&key, &[b"header", b"weights"]);
        assert!(verify_signature(&public, &[b"header", b"weights"], &sig));
        assert!(!verify_signature(&public, &[b"header", b"weightz"], &sig));
        let other = Secret::from_bytes(b"x").policy_signing().verifying_key();
        assert!(!verify_signature(&other, &[b"header", b"weights"], &sig));
        assert!(parse_public_key("12").is_err());
    }

    #[test]
    fn keys_travel_as_one_line() {
        let s = Secret::from_bytes(b"run");
        let keys = Keys {
            policy_signing: Some(s.policy_signing()),
            batch: Some(s.derive("batch")),
            stats: Some(s.derive("stats/learner")),
            channel: Some(s.derive("channel/actor-0")),
            channels: vec![
                (0, s.derive("channel/actor-0")),
                (7, s.derive("channel/actor-7")),
            ],
        };
        let back = Keys::from_line(&keys.to_line()).unwrap();
        assert_eq!(back.batch, keys.batch);
        assert_eq!(back.stats, keys.stats);
        assert_eq!(back.channel, keys.channel);
        assert_eq!(back.channel_of(7), keys.channel_of(7));
        assert!(back.channel_of(7).is_some() && back.channel_of(3).is_none());
        assert!(Keys::from_line("hindsight-keys-1 channel.x=00").is_err());
        assert_eq!(
            back.policy_signing.unwrap().to_bytes(),
            s.policy_signing().to_bytes()
        );
        assert!(Keys::from_line("hello").is_err());
        assert!(Keys::from_line("hindsight-keys-1 batch=zz").is_err());
        let none = Keys::from_line("hindsight-keys-1\n").unwrap();
        assert!(none.batch.is_none() && none.stats.is_none());
    }
}
