//! Bearer tokens with roles (viewer < operator < admin), stored as SHA-256 hashes and compared
//! in constant time, and the control lease: one operator at a time may move the robot.

use super::{ApiError, AppState};
use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::sync::{Arc, Mutex};
use subtle::ConstantTimeEq;

/// What a token may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Read everything, command nothing.
    Viewer,
    /// Command the robot (motion needs the lease; an emergency stop does not).
    Operator,
    /// Operator, and may break another's lease.
    Admin,
}

impl Role {
    /// snake_case name.
    pub const fn name(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Operator => "operator",
            Role::Admin => "admin",
        }
    }
}

impl std::str::FromStr for Role {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "viewer" => Ok(Role::Viewer),
            "operator" => Ok(Role::Operator),
            "admin" => Ok(Role::Admin),
            other => Err(format!("unknown role {other:?} (viewer, operator, admin)")),
        }
    }
}

struct Entry {
    name: String,
    role: Role,
    hash: [u8; 32],
}

/// The configured tokens. Only hashes are kept. Beside them, short-lived viewer tokens the
/// station gives its own report printer ([`Tokens::grant_viewer`]).
#[derive(Default)]
pub struct Tokens(Vec<Entry>, std::sync::Mutex<Vec<(Entry, std::time::Instant)>>);

fn hash(secret: &str) -> [u8; 32] {
    Sha256::digest(secret.as_bytes()).into()
}

impl Tokens {
    /// From `name:role:secret` entries separated by commas (e.g. `STATION_TOKENS`).
    pub fn parse(spec: &str) -> Result<Tokens, String> {
        let mut out = Vec::new();
        // A message never shows a secret: an entry is named by its place, or by its name once
        // it has the shape of one.
        for (n, item) in spec.split(',').map(str::trim).filter(|s| !s.is_empty()).enumerate() {
            let mut parts = item.splitn(3, ':');
            let (Some(name), Some(role), Some(secret)) = (parts.next(), parts.next(), parts.next()) else {
                return Err(format!("token entry {}: expected name:role:secret", n + 1));
            };
            let Ok(role) = role.parse::<Role>() else {
                return Err(format!(
                    "token entry {} ({name:?}): the role is not one of viewer, operator, admin (expected name:role:secret)",
                    n + 1
                ));
            };
            if secret.len() < 16 {
                return Err(format!("token {name:?}: the secret must be at least 16 characters"));
            }
            // A name is who the audit log says acted and who holds the lease; a secret is who
            // is let in: neither may stand for two tokens.
            let h = hash(secret);
            if out.iter().any(|e: &Entry| e.name == name) {
                return Err(format!("token {name:?}: that name is given twice"));
            }
            if out.iter().any(|e: &Entry| e.hash == h) {
                return Err(format!("token {name:?}: its secret is another token's too"));
            }
            out.push(Entry { name: name.to_owned(), role, hash: h });
        }
        Ok(Tokens(out, Default::default()))
    }

    /// Add one token.
    pub fn add(&mut self, name: &str, role: Role, secret: &str) {
        self.0.push(Entry { name: name.into(), role, hash: hash(secret) });
    }

    /// No token configured.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Who presents `secret`: every entry is compared, in constant time, whatever matches.
    pub fn check(&self, secret: &str) -> Option<Caller> {
        let h = hash(secret);
        let mut found = None;
        for e in &self.0 {
            if bool::from(e.hash.ct_eq(&h)) {
                found = Some(Caller { name: e.name.clone(), role: e.role });
            }
        }
        let mut granted = self.1.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        granted.retain(|(_, until)| *until > std::time::Instant::now());
        for (e, _) in granted.iter() {
            if bool::from(e.hash.ct_eq(&h)) {
                found = Some(Caller { name: e.name.clone(), role: e.role });
            }
        }
        found
    }

    /// A viewer token for `name` that works for `ttl` (the report printer's: it reads what a
    /// viewer may, and is gone after).
    pub fn grant_viewer(&self, name: &str, ttl: std::time::Duration) -> Result<String, ApiError> {
        let mut bytes = [0u8; 24];
        getrandom::fill(&mut bytes)
            .map_err(|e| ApiError::Internal(format!("no randomness for a token: {e}")))?;
        let secret: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        let e = Entry { name: name.into(), role: Role::Viewer, hash: hash(&secret) };
        let mut granted = self.1.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        granted.push((e, std::time::Instant::now() + ttl));
        Ok(secret)
    }
}

/// An authenticated caller.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    /// The token's name (in the audit log).
    pub name: String,
    /// Its role.
    pub role: Role,
}

impl Caller {
    /// Refuse unless the caller has at least `role`.
    pub fn require(&self, role: Role) -> Result<(), ApiError> {
        if self.role >= role { Ok(()) } else { Err(ApiError::Forbidden { need: role, have: self.role }) }
    }
}

impl FromRequestParts<AppState> for Caller {
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut Parts, st: &AppState) -> Result<Caller, ApiError> {
        let header = parts.headers.get(axum::http::header::AUTHORIZATION).and_then(|v| v.to_str().ok());
        let secret = header.and_then(|h| h.strip_prefix("Bearer ")).ok_or(ApiError::Unauthorized)?;
        st.tokens.check(secret.trim()).ok_or(ApiError::Unauthorized)
    }
}

/// A caller with the operator role, as a handler's argument: what the route needs is in its
/// signature. The check is made in [`super::handlers::audited`], not as a rejection, so a
/// refused command is audited like an accepted one (action, detail, the refusal's words).
pub struct Operator(pub Caller);

/// An operator who holds the control lease (motion and settings), checked as [`Operator`].
pub struct LeaseHolder(pub Caller);

/// What a handler's caller must be; checked by [`super::handlers::audited`].
pub trait Needs {
    /// The caller.
    fn caller(&self) -> &Caller;
    /// Refused unless the caller is what the route needs, now.
    fn check(&self, st: &AppState) -> Result<(), ApiError>;
}

impl Needs for Caller {
    fn caller(&self) -> &Caller {
        self
    }
    fn check(&self, _: &AppState) -> Result<(), ApiError> {
        Ok(())
    }
}

impl Needs for Operator {
    fn caller(&self) -> &Caller {
        &self.0
    }
    fn check(&self, _: &AppState) -> Result<(), ApiError> {
        self.0.require(Role::Operator)
    }
}

impl Needs for LeaseHolder {
    fn caller(&self) -> &Caller {
        &self.0
    }
    fn check(&self, st: &AppState) -> Result<(), ApiError> {
        self.0.require(Role::Operator)?;
        st.lease.require(&self.0)
    }
}

impl std::ops::Deref for Operator {
    type Target = Caller;
    fn deref(&self) -> &Caller {
        &self.0
    }
}

impl std::ops::Deref for LeaseHolder {
    type Target = Caller;
    fn deref(&self) -> &Caller {
        &self.0
    }
}

impl FromRequestParts<AppState> for Operator {
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut Parts, st: &AppState) -> Result<Self, ApiError> {
        Caller::from_request_parts(parts, st).await.map(Operator)
    }
}

impl FromRequestParts<AppState> for LeaseHolder {
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut Parts, st: &AppState) -> Result<Self, ApiError> {
        Caller::from_request_parts(parts, st).await.map(LeaseHolder)
    }
}

/// Who holds the control lease (served as [`crate::views::LeaseJson`]).
#[derive(Debug, Clone, PartialEq)]
pub struct LeaseGrant {
    /// Token name.
    pub holder: String,
    /// Why they took it.
    pub reason: String,
    /// Station clock when taken, s.
    pub since_s: f64,
}

impl From<&LeaseGrant> for crate::views::LeaseJson {
    fn from(l: &LeaseGrant) -> Self {
        crate::views::LeaseJson {
            holder: l.holder.clone(),
            reason: l.reason.clone(),
            since_s: crate::views::at(l.since_s, 1e-3),
        }
    }
}

/// The control lease.
#[derive(Clone, Default)]
pub struct Lease(Arc<Mutex<Option<LeaseGrant>>>);

impl Lease {
    /// The holder.
    pub fn get(&self) -> Option<LeaseGrant> {
        self.0.lock().expect("lease").clone()
    }

    /// Take it; an admin may break another's. Returns the new holder.
    pub fn take(
        &self,
        who: &Caller,
        reason: String,
        now_s: f64,
        break_it: bool,
    ) -> Result<LeaseGrant, ApiError> {
        let mut l = self.0.lock().expect("lease");
        match &*l {
            Some(h) if h.holder != who.name && !(break_it && who.role == Role::Admin) => {
                Err(ApiError::LeaseHeld { holder: h.holder.clone() })
            }
            _ => {
                let h = LeaseGrant { holder: who.name.clone(), reason, since_s: now_s };
                *l = Some(h.clone());
                Ok(h)
            }
        }
    }

    /// Give it back (the holder, or an admin).
    pub fn release(&self, who: &Caller) -> Result<(), ApiError> {
        let mut l = self.0.lock().expect("lease");
        match &*l {
            Some(h) if h.holder != who.name && who.role != Role::Admin => {
                Err(ApiError::LeaseHeld { holder: h.holder.clone() })
            }
            _ => {
                *l = None;
                Ok(())
            }
        }
    }

    /// Refuse unless `who` holds the lease.
    pub fn require(&self, who: &Caller) -> Result<(), ApiError> {
        match self.get() {
            Some(h) if h.holder == who.name => Ok(()),
            Some(h) => Err(ApiError::LeaseHeld { holder: h.holder }),
            None => Err(ApiError::NoLease),
        }
    }
}
