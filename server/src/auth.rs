//! Bearer tokens and roles.
//!
//! Tokens are kept only as sha256 hashes (the config may give them in clear; they are hashed
//! when loaded). A request's `Authorization: Bearer TOKEN` is hashed and looked up; the
//! extractors [`UserAuth`], [`WorkerAuth`] and [`AdminAuth`] decide what the role may reach:
//! users the user API (their own surfaces and jobs), workers the worker API only (403
//! elsewhere), admins everything. No token or an unknown one is 401.

use std::collections::HashMap;
use std::path::Path;

use axum::extract::FromRequestParts;
use axum::http::header;
use axum::http::request::Parts;
use sha2::{Digest, Sha256};

use crate::app::AppState;
use crate::config::{Role, TokenConfig};
use crate::error::ApiError;

/// Who is calling.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Principal {
    /// The owner name of surfaces and jobs the principal creates.
    pub name: String,
    pub role: Role,
}

impl Principal {
    /// Whether the principal sees everything owned by `owner`.
    pub fn may_see(&self, owner: &str) -> bool {
        self.role == Role::Admin || self.name == owner
    }
}

/// The known tokens, by hex sha256.
#[derive(Debug, Clone, Default)]
pub struct Tokens {
    by_hash: HashMap<String, Principal>,
}

/// Hex sha256 of a token.
pub fn hash_token(token: &str) -> String {
    hex::encode(Sha256::digest(token.as_bytes()))
}

impl Tokens {
    /// The tokens of the config (already checked by `Config::check`).
    pub fn from_config(tokens: &[TokenConfig]) -> Tokens {
        let mut t = Tokens::default();
        for c in tokens {
            let hash = match (&c.sha256, &c.token) {
                (Some(h), _) => h.to_ascii_lowercase(),
                (None, Some(tok)) => hash_token(tok),
                (None, None) => continue,
            };
            t.add_hash(hash, &c.name, c.role);
        }
        t
    }

    pub fn add_hash(&mut self, hash: String, name: &str, role: Role) {
        self.by_hash.insert(hash, Principal { name: name.to_string(), role });
    }

    pub fn is_empty(&self) -> bool {
        self.by_hash.is_empty()
    }

    pub fn lookup(&self, token: &str) -> Option<&Principal> {
        self.by_hash.get(&hash_token(token))
    }
}

/// A new random token: `mm_` and 64 hex digits (256 bits from the OS).
pub fn generate_token() -> std::io::Result<String> {
    let mut bytes = [0u8; 32];
    getrandom::fill(&mut bytes).map_err(|e| std::io::Error::other(e.to_string()))?;
    Ok(format!("mm_{}", hex::encode(bytes)))
}

/// The token stored in `path`, or a new one written there (mode 0600, atomically).
pub fn token_file(path: &Path) -> std::io::Result<String> {
    if let Ok(text) = std::fs::read_to_string(path) {
        let token = text.trim().to_string();
        if !token.is_empty() {
            return Ok(token);
        }
    }
    let token = generate_token()?;
    crate::blobs::write_private(path, format!("{token}\n").as_bytes())?;
    Ok(token)
}

fn principal(parts: &Parts, state: &AppState) -> Result<Principal, ApiError> {
    let value = parts
        .headers
        .get(header::AUTHORIZATION)
        .ok_or_else(|| ApiError::unauthorized("missing Authorization: Bearer TOKEN"))?;
    let text =
        value.to_str().map_err(|_| ApiError::unauthorized("malformed Authorization header"))?;
    let token = text
        .strip_prefix("Bearer ")
        .or_else(|| text.strip_prefix("bearer "))
        .ok_or_else(|| ApiError::unauthorized("the Authorization header is not a Bearer token"))?;
    state
        .tokens
        .lookup(token.trim())
        .cloned()
        .ok_or_else(|| ApiError::unauthorized("unknown token"))
}

/// A user or admin token (the user API).
#[derive(Debug, Clone)]
pub struct UserAuth(pub Principal);

/// A worker or admin token (the worker API).
#[derive(Debug, Clone)]
pub struct WorkerAuth(pub Principal);

/// An admin token.
#[derive(Debug, Clone)]
pub struct AdminAuth(pub Principal);

impl FromRequestParts<AppState> for UserAuth {
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let p = principal(parts, state)?;
        if p.role == Role::Worker {
            return Err(ApiError::forbidden("a worker token reaches only the worker API"));
        }
        Ok(UserAuth(p))
    }
}

impl FromRequestParts<AppState> for WorkerAuth {
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let p = principal(parts, state)?;
        if p.role == Role::User {
            return Err(ApiError::forbidden("the worker API needs a worker token"));
        }
        Ok(WorkerAuth(p))
    }
}

impl FromRequestParts<AppState> for AdminAuth {
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let p = principal(parts, state)?;
        if p.role != Role::Admin {
            return Err(ApiError::forbidden("this endpoint needs an admin token"));
        }
        Ok(AdminAuth(p))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_found_by_hash_only() {
        let cfg = [
            TokenConfig {
                name: "alice".into(),
                role: Role::User,
                sha256: None,
                token: Some("alice-token-0123456789".into()),
            },
            TokenConfig {
                name: "pool".into(),
                role: Role::Worker,
                sha256: Some(hash_token("worker-token-0123456789")),
                token: None,
            },
        ];
        let t = Tokens::from_config(&cfg);
        assert_eq!(t.lookup("alice-token-0123456789").unwrap().name, "alice");
        assert_eq!(t.lookup("worker-token-0123456789").unwrap().role, Role::Worker);
        assert!(t.lookup("nope").is_none());
        assert!(generate_token().unwrap().starts_with("mm_"));
    }
}
