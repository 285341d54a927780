//! Bearer tokens: reading them (file or environment, never echoed), sending them, and checking
//! them in constant time.

use std::path::PathBuf;

use anyhow::{Context, Result};
use subtle::ConstantTimeEq;
use tonic::Status;
use tonic::metadata::MetadataMap;

/// The `authorization` header value of a token, parsed once.
pub type Bearer = tonic::metadata::MetadataValue<tonic::metadata::Ascii>;

/// A secret from a file (trimmed), else from the environment variable `env`; `None` if neither.
pub fn read_token(file: Option<&PathBuf>, env: &str, what: &str) -> Result<Option<String>> {
    let token = match file {
        Some(path) => Some(
            std::fs::read_to_string(path)
                .with_context(|| format!("reading the {what} token file {}", path.display()))?
                .trim()
                .to_owned(),
        ),
        None => std::env::var(env).ok(),
    };
    match token {
        Some(t) if t.is_empty() => anyhow::bail!("the {what} token is empty"),
        other => Ok(other),
    }
}

/// The advisor's admin token (`LoadAdvisor`), from a file or `SELFTRANSFER_ADMIN_TOKEN`.
pub fn admin_token(file: Option<&PathBuf>) -> Result<Option<String>> {
    read_token(file, "SELFTRANSFER_ADMIN_TOKEN", "admin")
}

/// The learner's actor token, from a file or `SELFTRANSFER_ACTOR_TOKEN`.
pub fn actor_token(file: Option<&PathBuf>) -> Result<Option<String>> {
    read_token(file, "SELFTRANSFER_ACTOR_TOKEN", "actor")
}

/// The header value of a token (`None` passes through).
pub fn bearer(token: Option<String>) -> Result<Option<Bearer>> {
    token
        .map(|t| format!("Bearer {t}").parse())
        .transpose()
        .context("the actor token is not a valid header value")
}

/// A request carrying the token, when there is one.
pub fn authed<T>(message: T, token: Option<&Bearer>) -> tonic::Request<T> {
    let mut request = tonic::Request::new(message);
    if let Some(t) = token {
        request.metadata_mut().insert("authorization", t.clone());
    }
    request
}

/// Checks `authorization: Bearer <token>` against `expected` (in constant time); `what` names
/// the token in the error ("admin", "actor"). The scheme is case-insensitive (RFC 7235).
pub fn check_bearer(metadata: &MetadataMap, expected: &str, what: &str) -> Result<(), Status> {
    let given = metadata
        .get("authorization")
        .and_then(|v| v.to_str().ok())
        .and_then(bearer_token);
    match given {
        Some(token) if bool::from(token.as_bytes().ct_eq(expected.as_bytes())) => Ok(()),
        Some(_) => Err(Status::unauthenticated(format!(
            "the {what} token is wrong"
        ))),
        None => Err(Status::unauthenticated(format!(
            "this call needs `authorization: Bearer <{what} token>`"
        ))),
    }
}

/// The token of an `Authorization` value `Bearer <token>`, the scheme in any case.
fn bearer_token(value: &str) -> Option<&str> {
    let (scheme, token) = value.trim().split_once(' ')?;
    let token = token.trim_start();
    (scheme.eq_ignore_ascii_case("bearer") && !token.is_empty()).then_some(token)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::Code;

    fn with_authorization(value: &str) -> MetadataMap {
        let mut metadata = MetadataMap::new();
        metadata.insert("authorization", value.parse().unwrap());
        metadata
    }

    #[test]
    fn the_bearer_scheme_is_case_insensitive() {
        for value in [
            "Bearer s3cret",
            "bearer s3cret",
            "BEARER s3cret",
            "bEaReR  s3cret",
        ] {
            assert!(
                check_bearer(&with_authorization(value), "s3cret", "admin").is_ok(),
                "{value}"
            );
        }
        for value in [
            "Bearer s3cre",
            "Bearer s3cret2",
            "Basic s3cret",
            "Bearer",
            "s3cret",
        ] {
            let err = check_bearer(&with_authorization(value), "s3cret", "admin").unwrap_err();
            assert_eq!(err.code(), Code::Unauthenticated, "{value}");
        }
        let err = check_bearer(&MetadataMap::new(), "s3cret", "admin").unwrap_err();
        assert!(
            err.message().contains("Bearer <admin token>"),
            "{}",
            err.message()
        );
        assert_eq!(bearer_token("Bearer  abc"), Some("abc"));
        assert_eq!(bearer_token("Bearerabc"), None);
    }

    #[test]
    fn a_sent_token_passes_the_check() {
        let token = bearer(Some("s3cret".into())).unwrap();
        let request = authed((), token.as_ref());
        assert!(check_bearer(request.metadata(), "s3cret", "actor").is_ok());
    }
}
