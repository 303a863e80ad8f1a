//! What the hosts of a run that spans machines are told: the zenoh
//! endpoints they listen on or connect to and the run's join token,
//! checked where they are given (the launcher's flags, the link's).

use anyhow::{Context, Result, bail};

/// A join token: 32 hex digits from the system's random source.
pub fn new_token() -> Result<String> {
    use std::io::Read;
    let mut b = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut b))
        .context("cannot read /dev/urandom for a join token")?;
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
pub fn check_endpoint(flag: &str, endpoint: &str) -> Result<()> {
    let Some((proto, addr)) = endpoint.split_once('/') else {
        bail!("{flag} {endpoint:?}: an endpoint is PROTOCOL/HOST:PORT, e.g. tcp/10.0.0.1:7447");
    };
    let port_ok = addr
        .rsplit_once(':')
        .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok());
    // The link is built with zenoh's TCP transport only.
    if proto != "tcp" || !port_ok {
        bail!("{flag} {endpoint:?}: an endpoint is tcp/HOST:PORT, e.g. tcp/10.0.0.1:7447");
    }
    Ok(())
}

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
        assert!(check_endpoint("--listen", "tcp/10.0.0.1:7447").is_ok());
        assert!(check_endpoint("--listen", "tcp/[::]:7447").is_ok());
        let e = check_endpoint("--head", "10.0.0.1:7447").unwrap_err();
        assert!(e.to_string().contains("--head"), "{e}");
        assert!(check_endpoint("--head", "tcp/10.0.0.1").is_err());
        assert!(check_endpoint("--head", "udp/10.0.0.1:7447").is_err());
        assert!(
            check_endpoint("--head", "tls/10.0.0.1:7447").is_err(),
            "not built in"
        );
        assert!(check_token(&new_token().unwrap()).is_ok());
        assert!(check_token("short").is_err());
        assert!(check_token("0123456789abcdef:x").is_err());
    }
}
