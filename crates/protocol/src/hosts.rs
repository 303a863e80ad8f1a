//! What the hosts of a run that spans machines are told: the zenoh
//! endpoints they listen on or connect to and the run's join token,
//! checked where they are given (the launcher's flags, the link's).

use anyhow::{Context, Result, bail};

/// A join token: 32 hex digits from the system's random source.
pub fn new_token() -> Result<String> {
    let mut b = [0u8; 16];
    crate::auth::fill_random(&mut b).context("no randomness for a join token")?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

/// Refuses a token zenoh's dictionary file could not hold, or one too
/// short to guess at.
pub fn check_token(token: &str) -> Result<()> {
    if token.len() < 16 || !token.chars().all(|c| c.is_ascii_alphanumeric()) {
        bail!("a join token is at least 16 letters and digits (the head prints the run's)");
    }
    Ok(())
}

/// Refuses an endpoint that is not `tcp/HOST:PORT`, naming the flag it
/// came from.
pub fn check_endpoint(flag: &str, endpoint: &str, plain_tcp: bool) -> Result<()> {
    let Some((proto, addr)) = endpoint.split_once('/') else {
        bail!("{flag} {endpoint:?}: an endpoint is quic/HOST:PORT, e.g. quic/10.0.0.1:7447");
    };
    let port_ok = addr
        .rsplit_once(':')
        .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok());
    if !port_ok {
        bail!("{flag} {endpoint:?}: an endpoint is quic/HOST:PORT, e.g. quic/10.0.0.1:7447");
    }
    // The link is built with zenoh's QUIC (TLS 1.3) and TCP transports only.
    match (proto, plain_tcp) {
        ("quic", false) | ("tcp", true) => Ok(()),
        ("tcp", false) => bail!(
            "{flag} {endpoint:?}: plain TCP carries the run unencrypted, to a head nobody checks; use quic/{addr} (TLS 1.3), or say --plain-tcp to accept that"
        ),
        ("quic", true) => bail!("{flag} {endpoint:?}: --plain-tcp takes a tcp/HOST:PORT endpoint"),
        ("tls", _) => bail!(
            "{flag} {endpoint:?}: the link runs TLS inside QUIC, quic/{addr} (zenoh's TLS-over-TCP link is unsound under load)"
        ),
        _ => bail!("{flag} {endpoint:?}: an endpoint is quic/HOST:PORT, e.g. quic/10.0.0.1:7447"),
    }
}

/// Refuses what is not a certificate fingerprint as the head prints it.
pub fn check_fingerprint(fp: &str) -> Result<()> {
    if fp.len() != 64 || !fp.chars().all(|c| c.is_ascii_hexdigit()) {
        bail!(
            "--cert-sha256 {fp:?}: a certificate fingerprint is 64 hex digits, as the head printed it"
        );
    }
    Ok(())
}

/// What a launcher says when the link between hosts is plain TCP.
pub const PLAIN_TCP_WARNING: &str = "warning: --plain-tcp: the link between hosts is neither encrypted nor is the head authenticated; anyone on the network path can read the run's episodes and policies, and pose as its head";

/// Writes `text` to `path` readable by this user only (it holds a token).
pub fn write_secret(path: &std::path::Path, text: &str) -> Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .truncate(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    // A file that was there already keeps its mode through open.
    use std::os::unix::fs::PermissionsExt;
    f.set_permissions(std::fs::Permissions::from_mode(0o600))?;
    f.write_all(text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_and_tokens_are_checked() {
        assert!(check_endpoint("--listen", "quic/10.0.0.1:7447", false).is_ok());
        assert!(check_endpoint("--listen", "quic/[::1]:7447", false).is_ok());
        assert!(check_endpoint("--listen", "tls/10.0.0.1:7447", false).is_err());
        assert!(check_endpoint("--listen", "tcp/10.0.0.1:7447", true).is_ok());
        let e = check_endpoint("--head", "10.0.0.1:7447", false).unwrap_err();
        assert!(e.to_string().contains("--head"), "{e}");
        assert!(check_endpoint("--head", "quic/10.0.0.1", false).is_err());
        assert!(check_endpoint("--head", "udp/10.0.0.1:7447", false).is_err());
        let e = check_endpoint("--head", "tcp/10.0.0.1:7447", false).unwrap_err();
        assert!(e.to_string().contains("--plain-tcp"), "{e}");
        assert!(check_endpoint("--head", "quic/10.0.0.1:7447", true).is_err());
        assert!(check_fingerprint(&"ab".repeat(32)).is_ok());
        assert!(check_fingerprint("abc").is_err());
        assert!(check_fingerprint(&"zz".repeat(32)).is_err());
        assert!(check_token(&new_token().unwrap()).is_ok());
        assert!(check_token("short").is_err());
        assert!(check_token("0123456789abcdef:x").is_err());
    }
}
