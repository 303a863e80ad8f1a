//! The link's TLS. The link runs over QUIC (TLS 1.3 inside, on UDP): zenoh's
//! TLS-over-TCP link reads and writes one rustls stream from two tasks at
//! once, which rustls does not allow (zenoh issue 2557), and under load its
//! links dropped every two seconds until the process aborted (measured in
//! docs/BENCHMARKS.md). The head makes a certificate for the run
//! (self-signed, its listen address as the subject's name) and prints its
//! SHA-256 fingerprint in the join command; an actor host trusts that
//! certificate only, pinned by the fingerprint.
//!
//! zenoh takes trust anchors from a file and adds the public web PKI's
//! roots to them, so pinning is done twice: before its session opens, an
//! actor host makes a TLS handshake of its own with the head (on the TCP
//! port of the same number, where the head's link presents the same
//! certificate, `serve_certificate`) that accepts only a certificate of
//! that fingerprint, and hands zenoh that certificate (with name checking
//! on); then, on every link the session opens, it checks that the head's
//! certificate carries the run's common name, which no public authority
//! would issue, so a certificate of the web PKI for the head's address is
//! refused too.

use anyhow::{Context, Result, anyhow, bail};
use rustls::client::danger::{HandshakeSignatureValid, ServerCertVerified, ServerCertVerifier};
use rustls::pki_types::{CertificateDer, ServerName, UnixTime};
use rustls::{DigitallySignedStruct, SignatureScheme};
use sha2::{Digest, Sha256};
use std::net::{TcpStream, ToSocketAddrs};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The start of the common name of every head certificate; a random part follows.
const CN_PREFIX: &str = "hindsight-head-";

/// The SHA-256 of a certificate's DER bytes, as 64 hex digits.
pub fn fingerprint(der: &[u8]) -> String {
    Sha256::digest(der)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// HOST and PORT of a `quic/HOST:PORT` (or `tcp/…`) endpoint; HOST without
/// an IPv6 address's brackets.
pub fn host_port(endpoint: &str) -> Result<(String, u16)> {
    let addr = endpoint
        .split_once('/')
        .map(|(_, a)| a)
        .ok_or_else(|| anyhow!("{endpoint:?} is not PROTOCOL/HOST:PORT"))?;
    let (host, port) = addr
        .rsplit_once(':')
        .ok_or_else(|| anyhow!("{endpoint:?} has no port"))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    Ok((host.to_string(), port.parse()?))
}

/// The common name and the subject's alternative names of a certificate.
fn names(der: &[u8]) -> Result<(String, Vec<String>)> {
    use x509_parser::prelude::*;
    let (_, cert) =
        X509Certificate::from_der(der).map_err(|e| anyhow!("not a certificate: {e}"))?;
    let cn = cert
        .subject()
        .iter_common_name()
        .next()
        .and_then(|cn| cn.as_str().ok())
        .unwrap_or_default()
        .to_string();
    let mut sans = Vec::new();
    if let Ok(Some(ext)) = cert.subject_alternative_name() {
        for n in &ext.value.general_names {
            match n {
                GeneralName::DNSName(d) => sans.push(d.to_string()),
                GeneralName::IPAddress(b) => match b.len() {
                    4 => sans.push(std::net::Ipv4Addr::from(<[u8; 4]>::try_from(*b)?).to_string()),
                    16 => {
                        sans.push(std::net::Ipv6Addr::from(<[u8; 16]>::try_from(*b)?).to_string())
                    }
                    _ => {}
                },
                _ => {}
            }
        }
    }
    Ok((cn, sans))
}

/// The head's certificate and key for a run listening on `host`, in
/// `cert` and `key` (0600): the ones there already when they are a head
/// certificate for that host (a resumed run keeps its fingerprint, so its
/// actor hosts need no new join command), else new ones. Returns the
/// certificate's fingerprint.
pub fn head_certificate(host: &str, cert: &Path, key: &Path) -> Result<String> {
    if let Ok(pem) = std::fs::read(cert)
        && key.is_file()
        && let Ok(p) = pem::parse(&pem)
        && let Ok((cn, sans)) = names(p.contents())
        && cn.starts_with(CN_PREFIX)
        && sans.iter().any(|s| s == host)
    {
        return Ok(fingerprint(p.contents()));
    }
    if host.is_empty() || host == "0.0.0.0" || host == "::" {
        bail!(
            "--listen {host:?}: over QUIC the head listens on the address actor hosts connect to (its certificate names it), not on every address"
        );
    }
    let mut params = rcgen::CertificateParams::new(vec![host.to_string()])
        .with_context(|| format!("{host:?} cannot name a certificate"))?;
    let mut nonce = [0u8; 16];
    protocol::auth::fill_random(&mut nonce)?;
    let cn = format!(
        "{CN_PREFIX}{}",
        fingerprint(&nonce).get(..32).unwrap_or_default()
    );
    params
        .distinguished_name
        .push(rcgen::DnType::CommonName, cn);
    let pair = rcgen::KeyPair::generate().context("cannot make the head's TLS key")?;
    let made = params
        .self_signed(&pair)
        .context("cannot make the head's TLS certificate")?;
    protocol::hosts::write_secret(key, &pair.serialize_pem())?;
    protocol::tensorfile::write_atomic(cert, made.pem().as_bytes())?;
    Ok(fingerprint(made.der()))
}

/// Accepts a server's certificate only by its fingerprint; what it was
/// offered is kept for the refusal's message.
#[derive(Debug)]
struct Pinned {
    pin: String,
    provider: Arc<rustls::crypto::CryptoProvider>,
    offered: Mutex<Option<Vec<u8>>>,
}

impl ServerCertVerifier for Pinned {
    fn verify_server_cert(
        &self,
        end_entity: &CertificateDer<'_>,
        _intermediates: &[CertificateDer<'_>],
        _server_name: &ServerName<'_>,
        _ocsp_response: &[u8],
        _now: UnixTime,
    ) -> Result<ServerCertVerified, rustls::Error> {
        if let Ok(mut o) = self.offered.lock() {
            *o = Some(end_entity.to_vec());
        }
        if fingerprint(end_entity) == self.pin {
            Ok(ServerCertVerified::assertion())
        } else {
            Err(rustls::Error::General("not the run's certificate".into()))
        }
    }

    fn verify_tls12_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls12_signature(
            message,
            cert,
            dss,
            &self.provider.signature_verification_algorithms,
        )
    }

    fn verify_tls13_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls13_signature(
            message,
            cert,
            dss,
            &self.provider.signature_verification_algorithms,
        )
    }

    fn supported_verify_schemes(&self) -> Vec<SignatureScheme> {
        self.provider
            .signature_verification_algorithms
            .supported_schemes()
    }
}

/// What one pinned handshake with the head gave.
#[derive(Debug)]
pub enum Fetched {
    /// The run's certificate (DER) and its common name.
    Run { der: Vec<u8>, cn: String },
    /// The head answered with another certificate: its fingerprint.
    Other(String),
    /// Nothing answered (yet), or not TLS: why.
    NoAnswer(String),
}

/// One TLS handshake with `host:port` that accepts only the certificate
/// whose fingerprint is `pin`.
pub fn fetch_pinned(host: &str, port: u16, pin: &str) -> Fetched {
    // ring, as zenoh's own TLS uses (its post-quantum key exchange is in
    // aws-lc-rs, which would build a second crypto library).
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let verifier = Arc::new(Pinned {
        pin: pin.to_ascii_lowercase(),
        provider: provider.clone(),
        offered: Mutex::new(None),
    });
    let attempt = || -> Result<()> {
        let config = rustls::ClientConfig::builder_with_provider(provider.clone())
            .with_safe_default_protocol_versions()?
            .dangerous()
            .with_custom_certificate_verifier(verifier.clone())
            .with_no_client_auth();
        let name = ServerName::try_from(host.to_string())?;
        let mut conn = rustls::ClientConnection::new(Arc::new(config), name)?;
        let addr = (host, port)
            .to_socket_addrs()?
            .next()
            .ok_or_else(|| anyhow!("{host} has no address"))?;
        let mut sock = TcpStream::connect_timeout(&addr, Duration::from_secs(3))?;
        sock.set_read_timeout(Some(Duration::from_secs(5)))?;
        sock.set_write_timeout(Some(Duration::from_secs(5)))?;
        while conn.is_handshaking() {
            conn.complete_io(&mut sock)?;
        }
        conn.send_close_notify();
        let _ = conn.complete_io(&mut sock);
        Ok(())
    };
    let result = attempt();
    let offered = verifier.offered.lock().ok().and_then(|o| o.clone());
    match (result, offered) {
        (Ok(()), Some(der)) => match names(&der) {
            Ok((cn, _)) if cn.starts_with(CN_PREFIX) => Fetched::Run { der, cn },
            _ => Fetched::Other(fingerprint(&der)),
        },
        (Err(_), Some(der)) if fingerprint(&der) != pin.to_ascii_lowercase() => {
            Fetched::Other(fingerprint(&der))
        }
        (Err(e), _) => Fetched::NoAnswer(format!("{e:#}")),
        (Ok(()), None) => Fetched::NoAnswer("no certificate".into()),
    }
}

/// On the head: answers TLS handshakes on TCP `host:port` with the run's
/// certificate (from `cert` and `key`, PEM), one at a time, each given a
/// few seconds, then closes them; nothing else is read or sent. So an
/// actor host can check the certificate against its pin before zenoh's
/// session (QUIC, on UDP) opens. Runs in a thread of its own for the
/// link's life.
pub fn serve_certificate(host: &str, port: u16, cert: &Path, key: &Path) -> Result<()> {
    let certs = pem::parse_many(std::fs::read(cert)?)?
        .into_iter()
        .map(|p| CertificateDer::from(p.into_contents()))
        .collect::<Vec<_>>();
    let key = pem::parse(std::fs::read(key)?)?;
    let key = rustls::pki_types::PrivateKeyDer::Pkcs8(key.into_contents().into());
    #[allow(deprecated)] // ring, as above
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = Arc::new(
        rustls::ServerConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()?
            .with_no_client_auth()
            .with_single_cert(certs, key)
            .context("the head's certificate and key do not fit")?,
    );
    let listener = std::net::TcpListener::bind((host, port))
        .with_context(|| format!("cannot listen on TCP {host}:{port} for the certificate check"))?;
    // Up to this many handshakes at once, each with a deadline: a peer
    // that opens connections and sends nothing holds one of them for
    // `HANDSHAKE_DEADLINE` at most.
    const AT_ONCE: usize = 16;
    let busy = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    std::thread::Builder::new()
        .name("certificate".into())
        .spawn(move || {
            for sock in listener.incoming() {
                let Ok(sock) = sock else { continue };
                if busy.load(std::sync::atomic::Ordering::Relaxed) >= AT_ONCE {
                    continue; // dropped: the peer tries again
                }
                busy.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let (config, done) = (config.clone(), busy.clone());
                let spawned = std::thread::Builder::new()
                    .name("certificate-handshake".into())
                    .spawn(move || {
                        show_certificate(sock, config);
                        done.fetch_sub(1, std::sync::atomic::Ordering::Relaxed);
                    });
                if spawned.is_err() {
                    busy.fetch_sub(1, std::sync::atomic::Ordering::Relaxed);
                }
            }
        })?;
    Ok(())
}

/// How long one peer may take over the handshake that shows it the
/// certificate.
const HANDSHAKE_DEADLINE: Duration = Duration::from_secs(5);

/// One handshake, within `HANDSHAKE_DEADLINE`, then the connection closes.
fn show_certificate(mut sock: TcpStream, config: Arc<rustls::ServerConfig>) {
    let Ok(mut conn) = rustls::ServerConnection::new(config) else {
        return;
    };
    let start = std::time::Instant::now();
    while conn.is_handshaking() {
        let Some(left) = HANDSHAKE_DEADLINE
            .checked_sub(start.elapsed())
            .filter(|d| !d.is_zero())
        else {
            return;
        };
        let _ = sock.set_read_timeout(Some(left));
        let _ = sock.set_write_timeout(Some(left));
        if conn.complete_io(&mut sock).is_err() {
            return;
        }
    }
    conn.send_close_notify();
    let _ = conn.complete_io(&mut sock);
}

/// Writes a certificate (DER) as the PEM file zenoh reads trust anchors from.
pub fn write_pem(path: &Path, der: &[u8]) -> Result<()> {
    protocol::tensorfile::write_atomic(
        path,
        pem::encode(&pem::Pem::new("CERTIFICATE", der.to_vec())).as_bytes(),
    )
}

/// Whether a link's authentication id (the common name of the peer's
/// certificate, for TLS) is the run head's.
pub fn is_head(auth_id: Option<&str>, cn: &str) -> bool {
    auth_id == Some(cn)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_head_certificate_is_kept_for_its_host_and_made_anew_for_another() {
        let dir = std::env::temp_dir().join(format!("hindsight-tls-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (cert, key) = (dir.join("cert.pem"), dir.join("key.pem"));
        let a = head_certificate("10.0.0.1", &cert, &key).unwrap();
        protocol::hosts::check_fingerprint(&a).unwrap();
        assert_eq!(head_certificate("10.0.0.1", &cert, &key).unwrap(), a);
        let b = head_certificate("head.example", &cert, &key).unwrap();
        assert_ne!(a, b);
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&key).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        assert!(head_certificate("0.0.0.0", &dir.join("c2"), &dir.join("k2")).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn endpoints_split() {
        assert_eq!(
            host_port("quic/10.0.0.1:7447").unwrap(),
            ("10.0.0.1".into(), 7447)
        );
        assert_eq!(host_port("quic/[::1]:7447").unwrap(), ("::1".into(), 7447));
    }
}
