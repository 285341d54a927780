//! TLS for every gRPC endpoint (rustls through tonic), from PEM files.
//!
//! Servers (`advisor`, `learner`) take a certificate chain and its private key. Clients take
//! the CA certificate that signed the servers' certificates; it is set once per process
//! ([`set_client_tls`]) and every channel made by [`crate::channel::endpoint`] then speaks TLS,
//! so a rollout worker, the learner's advisor pusher and the command-line probes all follow
//! the same flag.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{Context, Result, bail};
use tonic::transport::{Certificate, ClientTlsConfig, Identity, ServerTlsConfig};

fn read(path: &Path, what: &str) -> Result<Vec<u8>> {
    let bytes =
        std::fs::read(path).with_context(|| format!("reading the {what} {}", path.display()))?;
    if !bytes.starts_with(b"-----BEGIN") && !String::from_utf8_lossy(&bytes).contains("-----BEGIN")
    {
        bail!("{} is not a PEM file (the {what})", path.display());
    }
    Ok(bytes)
}

/// A server's certificate chain and private key (PEM).
#[derive(Clone, Debug)]
pub struct ServerTls {
    pub cert: PathBuf,
    pub key: PathBuf,
}

impl ServerTls {
    /// Both files or neither: `Some` only when TLS is asked for.
    pub fn from_flags(cert: Option<PathBuf>, key: Option<PathBuf>) -> Result<Option<Self>> {
        match (cert, key) {
            (Some(cert), Some(key)) => Ok(Some(Self { cert, key })),
            (None, None) => Ok(None),
            _ => bail!("--tls-cert and --tls-key go together"),
        }
    }

    pub fn config(&self) -> Result<ServerTlsConfig> {
        let identity = Identity::from_pem(
            read(&self.cert, "TLS certificate")?,
            read(&self.key, "TLS private key")?,
        );
        Ok(ServerTlsConfig::new().identity(identity))
    }
}

/// What clients trust: a CA certificate (PEM) and, optionally, the name to verify in the
/// servers' certificates (default: the host of the address dialled).
#[derive(Clone, Debug)]
pub struct ClientTls {
    pub ca: PathBuf,
    pub domain: Option<String>,
}

impl ClientTls {
    pub fn config(&self) -> Result<ClientTlsConfig> {
        let mut c = ClientTlsConfig::new()
            .ca_certificate(Certificate::from_pem(read(&self.ca, "TLS CA certificate")?));
        if let Some(d) = &self.domain {
            c = c.domain_name(d.clone());
        }
        Ok(c)
    }
}

static CLIENT_TLS: OnceLock<ClientTlsConfig> = OnceLock::new();

/// Makes every client channel of this process use TLS with `tls` (call once, at start-up).
pub fn set_client_tls(tls: &ClientTls) -> Result<()> {
    let config = tls.config()?;
    if CLIENT_TLS.set(config).is_err() {
        bail!("client TLS is already configured");
    }
    Ok(())
}

/// The process's client TLS settings, if any.
pub fn client_tls() -> Option<&'static ClientTlsConfig> {
    CLIENT_TLS.get()
}
