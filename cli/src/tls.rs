//! TLS flags, on the commands that serve (`--tls-cert`, `--tls-key`) or connect (`--tls-ca`,
//! `--tls-domain`). PEM files; each flag also reads an environment variable.

use std::path::PathBuf;

use anyhow::Result;
use selftransfer_service::tls::{ClientTls, ServerTls, set_client_tls};

// Serving TLS (advisor, learner).
#[derive(clap::Args)]
pub struct ServerTlsArgs {
    /// Serve TLS with this certificate chain ...
    #[arg(long, env = "SELFTRANSFER_TLS_CERT", help_heading = "TLS")]
    tls_cert: Option<PathBuf>,
    /// ... and this private key.
    #[arg(long, env = "SELFTRANSFER_TLS_KEY", help_heading = "TLS")]
    tls_key: Option<PathBuf>,
}

impl ServerTlsArgs {
    /// The server's TLS, or `None` without the flags (a bad file fails here, before anything
    /// starts).
    pub fn load(&self) -> Result<Option<ServerTls>> {
        let tls = ServerTls::from_flags(self.tls_cert.clone(), self.tls_key.clone())?;
        if let Some(tls) = &tls {
            tls.config()?;
        }
        Ok(tls)
    }
}

// Connecting with TLS (actor, learner to advisor, advise, health, status, bench advisor).
#[derive(clap::Args)]
pub struct ClientTlsArgs {
    /// Connect with TLS, trusting this CA certificate.
    #[arg(long, env = "SELFTRANSFER_TLS_CA", help_heading = "TLS")]
    tls_ca: Option<PathBuf>,
    /// The name to verify in the servers' certificates (default: the host dialled).
    #[arg(long, env = "SELFTRANSFER_TLS_DOMAIN", help_heading = "TLS")]
    tls_domain: Option<String>,
}

impl ClientTlsArgs {
    /// Sets up the process's client TLS (a bad file fails here, before anything starts).
    pub fn apply(&self) -> Result<()> {
        if let Some(ca) = self.tls_ca.clone() {
            set_client_tls(&ClientTls {
                ca,
                domain: self.tls_domain.clone(),
            })?;
        }
        Ok(())
    }
}
