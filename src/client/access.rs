//! The client side of the service's access control, shared by `lps client` and `lps health`:
//! a channel with optional TLS (custom root CA, client certificate for mutual TLS) and an
//! optional bearer token added to each request.

use std::path::PathBuf;
use tonic::metadata::MetadataValue;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};

use crate::{Error, Result};

/// How a client reaches a server.
#[derive(Debug, Clone, Default)]
pub struct ClientAccess {
    /// PEM root CA that signed the server certificate; set to use TLS (`https://` addresses).
    pub tls_ca: Option<PathBuf>,
    /// Server name to verify when it differs from the address's host.
    pub tls_domain: Option<String>,
    /// PEM client certificate and key, for servers that require mutual TLS.
    pub tls_client_cert: Option<(PathBuf, PathBuf)>,
    /// Bearer token sent as `authorization: Bearer <token>`.
    pub token: Option<String>,
}

fn read(path: &PathBuf, what: &str) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| {
        Error::usage(
            format!("the {what} {}", path.display()),
            format!("cannot read: {e}"),
        )
    })
}

impl ClientAccess {
    /// A channel builder for `addr` with this TLS set-up (not yet connected).
    pub fn endpoint(&self, addr: &str) -> Result<tonic::transport::Endpoint> {
        let mut endpoint = Channel::from_shared(addr.to_string())
            .map_err(|e| Error::usage(format!("the address {addr}"), e.to_string()))?;
        if self.tls_ca.is_some() || self.tls_client_cert.is_some() || addr.starts_with("https://") {
            let mut tls = ClientTlsConfig::new();
            if let Some(ca) = &self.tls_ca {
                tls = tls.ca_certificate(Certificate::from_pem(read(ca, "TLS root CA")?));
            }
            if let Some(domain) = &self.tls_domain {
                tls = tls.domain_name(domain.clone());
            }
            if let Some((cert, key)) = &self.tls_client_cert {
                tls = tls.identity(Identity::from_pem(
                    read(cert, "client certificate")?,
                    read(key, "client key")?,
                ));
            }
            endpoint = endpoint
                .tls_config(tls)
                .map_err(|e| Error::usage(format!("TLS set-up for {addr}"), e.to_string()))?;
        }
        Ok(endpoint)
    }

    /// Adds the bearer token (if any) to `request`.
    pub fn authorize<T>(&self, request: &mut tonic::Request<T>) -> Result<()> {
        if let Some(token) = &self.token {
            let value: MetadataValue<_> = format!("Bearer {token}").parse().map_err(|_| {
                Error::usage("the token", "holds characters not allowed in a header")
            })?;
            request.metadata_mut().insert("authorization", value);
        }
        Ok(())
    }
}
