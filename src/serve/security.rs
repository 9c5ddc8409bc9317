//! Access control of `lps serve`: TLS (optionally mutual) and bearer tokens.
//!
//! Tokens come from a file (one per line, `#` comments) and/or the `LPS_TOKENS` variable
//! (comma-separated). They are never logged (the `Debug` of [`Tokens`] prints only how many
//! there are) and are compared in constant time. Every RPC except `grpc.health.v1.Health` needs
//! `authorization: Bearer <token>`; a missing or wrong one is UNAUTHENTICATED.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use subtle::ConstantTimeEq;
use tonic::transport::{Certificate, Identity, ServerTlsConfig};
use tonic::{Request, Status};

use crate::{Error, Result};

/// Where TLS material comes from (PEM files).
#[derive(Debug, Clone)]
pub struct TlsFiles {
    /// The server's certificate chain.
    pub cert: PathBuf,
    /// The server's private key.
    pub key: PathBuf,
    /// When set, clients must present a certificate signed by this CA (mutual TLS).
    pub client_ca: Option<PathBuf>,
}

/// How long a client may take to finish the TLS handshake.
pub const TLS_HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);

fn read_pem(path: &Path, what: &str) -> Result<Vec<u8>> {
    let named = || format!("the {what} {}", path.display());
    let bytes =
        std::fs::read(path).map_err(|e| Error::usage(named(), format!("cannot read: {e}")))?;
    if !String::from_utf8_lossy(&bytes).contains("-----BEGIN ") {
        return Err(Error::usage(named(), "not PEM (no -----BEGIN line)"));
    }
    Ok(bytes)
}

impl TlsFiles {
    /// The tonic server TLS configuration; the files are read (and their form checked) now.
    pub fn server_config(&self) -> Result<ServerTlsConfig> {
        let identity = Identity::from_pem(
            read_pem(&self.cert, "TLS certificate (--tls-cert)")?,
            read_pem(&self.key, "TLS key (--tls-key)")?,
        );
        let mut config = ServerTlsConfig::new()
            .identity(identity)
            .timeout(TLS_HANDSHAKE_TIMEOUT);
        if let Some(ca) = &self.client_ca {
            config = config.client_ca_root(Certificate::from_pem(read_pem(
                ca,
                "client CA (--tls-client-ca)",
            )?));
        }
        Ok(config)
    }
}

/// The accepted bearer tokens (possibly none: then nothing is checked).
#[derive(Clone, Default)]
pub struct Tokens {
    accepted: Arc<Vec<Vec<u8>>>,
}

impl std::fmt::Debug for Tokens {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Tokens({} accepted, values hidden)", self.accepted.len())
    }
}

impl Tokens {
    /// Tokens from `file` (one per line; blank lines and `#` comments skipped) plus `inline`
    /// (comma-separated, e.g. the `LPS_TOKENS` variable). An empty or unreadable file is an
    /// error, so a typo never silently turns authentication off.
    pub fn load(file: Option<&Path>, inline: Option<&str>) -> Result<Self> {
        let mut accepted = Vec::new();
        if let Some(path) = file {
            let named = || format!("the token file {}", path.display());
            let text = std::fs::read_to_string(path)
                .map_err(|e| Error::usage(named(), format!("cannot read: {e}")))?;
            let before = accepted.len();
            accepted.extend(
                text.lines()
                    .map(str::trim)
                    .filter(|l| !l.is_empty() && !l.starts_with('#'))
                    .map(|l| l.as_bytes().to_vec()),
            );
            if accepted.len() == before {
                return Err(Error::usage(named(), "holds no token"));
            }
        }
        if let Some(list) = inline {
            accepted.extend(
                list.split(',')
                    .map(str::trim)
                    .filter(|t| !t.is_empty())
                    .map(|t| t.as_bytes().to_vec()),
            );
        }
        if let Some(short) = accepted.iter().find(|t| t.len() < 16) {
            return Err(Error::usage(
                "a bearer token",
                format!(
                    "{} characters long; use at least 16 (e.g. `openssl rand -hex 32`)",
                    short.len()
                ),
            ));
        }
        Ok(Self {
            accepted: Arc::new(accepted),
        })
    }

    /// Whether any token is configured (authentication on).
    pub fn enabled(&self) -> bool {
        !self.accepted.is_empty()
    }

    /// Whether `candidate` is one of the tokens; every token is compared, each in constant time.
    pub fn accepts(&self, candidate: &[u8]) -> bool {
        let mut any = subtle::Choice::from(0);
        for token in self.accepted.iter() {
            any |= token.as_slice().ct_eq(candidate);
        }
        bool::from(any)
    }

    /// Checks an `authorization` header value (`Bearer <token>`); `Ok` when auth is off.
    pub fn check_header(&self, value: Option<&[u8]>) -> Result<(), &'static str> {
        if !self.enabled() {
            return Ok(());
        }
        let value = value.ok_or("missing `authorization: Bearer <token>` metadata")?;
        let token = value
            .strip_prefix(b"Bearer ")
            .ok_or("the `authorization` metadata must be `Bearer <token>`")?;
        if self.accepts(token) {
            Ok(())
        } else {
            Err("the bearer token is not accepted")
        }
    }
}

/// A tonic interceptor that requires an accepted bearer token.
#[derive(Clone, Debug)]
pub struct RequireToken(pub Tokens);

impl tonic::service::Interceptor for RequireToken {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        match self.0.check_header(
            request
                .metadata()
                .get("authorization")
                .map(|v| v.as_bytes()),
        ) {
            Ok(()) => Ok(request),
            Err(reason) => {
                ::metrics::counter!(super::metric_names::UNAUTHENTICATED).increment(1);
                Err(Status::unauthenticated(reason))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_loaded_checked_and_never_printed() {
        let dir = tempfile::tempdir().expect("tempdir");
        let file = dir.path().join("tokens");
        std::fs::write(
            &file,
            "# robots\n0123456789abcdef0123\n\n  fedcba9876543210fedc  \n",
        )
        .expect("write");
        let tokens = Tokens::load(Some(&file), Some("inline-token-0123456789")).expect("load");
        assert!(
            tokens.accepts(b"0123456789abcdef0123")
                && tokens.accepts(b"fedcba9876543210fedc")
                && tokens.accepts(b"inline-token-0123456789")
        );
        assert!(
            !tokens.accepts(b"0123456789abcdef012")
                && !tokens.accepts(b"")
                && !tokens.accepts(b"# robots")
        );
        assert_eq!(
            tokens.check_header(Some(b"Bearer 0123456789abcdef0123")),
            Ok(())
        );
        assert!(
            tokens.check_header(None).is_err()
                && tokens.check_header(Some(b"0123456789abcdef0123")).is_err()
        );
        assert!(!format!("{tokens:?}").contains("0123"), "{tokens:?}");
        assert!(
            Tokens::default().check_header(None).is_ok(),
            "no tokens: auth off"
        );

        std::fs::write(&file, "# nothing here\n").expect("write");
        assert!(
            Tokens::load(Some(&file), None)
                .unwrap_err()
                .to_string()
                .contains("holds no token")
        );
        assert!(
            Tokens::load(None, Some("short"))
                .unwrap_err()
                .to_string()
                .contains("at least 16")
        );
        let absent = Tokens::load(Some(&dir.path().join("absent")), None)
            .unwrap_err()
            .to_string();
        assert!(
            absent.starts_with("the token file") && absent.contains("absent: cannot read"),
            "{absent}"
        );
    }

    #[test]
    fn tls_files_that_are_not_pem_are_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let cert = dir.path().join("cert.pem");
        std::fs::write(&cert, "not a certificate").expect("write");
        let files = TlsFiles {
            cert: cert.clone(),
            key: cert.clone(),
            client_ca: None,
        };
        let error = files.server_config().unwrap_err().to_string();
        assert!(
            error.contains("--tls-cert") && error.contains("not PEM"),
            "{error}"
        );
    }
}
