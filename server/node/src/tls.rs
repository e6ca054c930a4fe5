//! TLS for the uplink (`wss://`): a rustls client configuration that trusts the webpki roots and,
//! with `--ca`, the certificates of a private CA, using the ring crypto provider explicitly.
//! A `wss://` aggregator is always verified; nothing falls back to plain `ws://`.

use std::path::Path;
use std::sync::Arc;

use rustls::pki_types::CertificateDer;
use rustls::pki_types::pem::PemObject;
use thiserror::Error;

/// Why the TLS client configuration could not be built.
#[derive(Debug, Error)]
pub enum TlsError {
    #[error("CA file {path}: {why}")]
    Ca { path: String, why: String },
    #[error("TLS: {0}")]
    Config(String),
}

/// The certificates of a PEM file (a CA, or a chain).
pub fn read_pem_certs(path: &Path) -> Result<Vec<CertificateDer<'static>>, TlsError> {
    let err = |why: String| TlsError::Ca {
        path: path.display().to_string(),
        why,
    };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let certs = CertificateDer::pem_slice_iter(&bytes)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| err(format!("not PEM certificates: {e}")))?;
    if certs.is_empty() {
        return Err(err("holds no PEM certificate (BEGIN CERTIFICATE)".into()));
    }
    Ok(certs)
}

/// The crypto provider: ring, chosen explicitly. rustls 0.23.48 deprecates it for lacking
/// post-quantum key exchange; aws-lc-rs has that but needs cmake and nasm to build.
#[allow(deprecated)]
pub fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

/// A client configuration trusting the webpki roots plus every certificate in `ca_pem`.
pub fn client_config(ca_pem: Option<&Path>) -> Result<Arc<rustls::ClientConfig>, TlsError> {
    let mut roots = rustls::RootCertStore::empty();
    roots.extend(webpki_roots::TLS_SERVER_ROOTS.iter().cloned());
    if let Some(path) = ca_pem {
        for cert in read_pem_certs(path)? {
            roots.add(cert).map_err(|e| TlsError::Ca {
                path: path.display().to_string(),
                why: format!("not a usable CA certificate: {e}"),
            })?;
        }
    }
    let config = rustls::ClientConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()
        .map_err(|e| TlsError::Config(e.to_string()))?
        .with_root_certificates(roots)
        .with_no_client_auth();
    Ok(Arc::new(config))
}

/// Whether `url` asks for TLS (`wss://` or `https://`).
pub fn is_tls_url(url: &str) -> bool {
    let lower = url.trim().to_ascii_lowercase();
    lower.starts_with("wss://") || lower.starts_with("https://")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_or_empty_ca_file_is_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let missing = dir.path().join("nope.pem");
        let e = client_config(Some(&missing)).expect_err("missing");
        assert!(e.to_string().contains("nope.pem"), "{e}");
        let empty = dir.path().join("empty.pem");
        std::fs::write(&empty, "hello\n").expect("write");
        let e = client_config(Some(&empty)).expect_err("empty");
        assert!(
            e.to_string().contains("empty.pem") && e.to_string().contains("no PEM"),
            "{e}"
        );
        assert!(client_config(None).is_ok());
    }
}
