//! The address, TLS and token flags shared by the commands that reach a server (`lps client`,
//! `lps imagine`, `lps health`).

use std::path::PathBuf;

/// Where a server is and how to reach it.
#[derive(Debug, Clone, clap::Args)]
pub struct ServerArgs {
    /// Server address.
    #[arg(
        long,
        env = "LPS_CLIENT_ADDR",
        default_value = "http://127.0.0.1:50051"
    )]
    pub addr: String,
    /// TLS and token.
    #[command(flatten)]
    pub access: AccessArgs,
}

/// How a client reaches a server: TLS and the bearer token.
#[derive(Debug, Clone, clap::Args)]
pub struct AccessArgs {
    /// PEM root CA of the server's certificate (turns TLS on; use an https:// address).
    #[arg(long, env = "LPS_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
    /// Server name to verify, when it differs from the address's host.
    #[arg(long, env = "LPS_TLS_DOMAIN")]
    pub tls_domain: Option<String>,
    /// PEM client certificate, for servers that require mutual TLS (with --tls-client-key).
    #[arg(long, env = "LPS_TLS_CLIENT_CERT", requires = "tls_client_key")]
    pub tls_client_cert: Option<PathBuf>,
    /// PEM client key.
    #[arg(long, env = "LPS_TLS_CLIENT_KEY", requires = "tls_client_cert")]
    pub tls_client_key: Option<PathBuf>,
    /// Bearer token: read from this environment variable only (not a flag, so it never shows
    /// in process lists).
    #[arg(skip = std::env::var("LPS_TOKEN").ok())]
    pub token: Option<String>,
}

impl AccessArgs {
    pub fn access(&self) -> lps::client::access::ClientAccess {
        lps::client::access::ClientAccess {
            tls_ca: self.tls_ca.clone(),
            tls_domain: self.tls_domain.clone(),
            tls_client_cert: self
                .tls_client_cert
                .clone()
                .zip(self.tls_client_key.clone()),
            token: self.token.clone(),
        }
    }
}
