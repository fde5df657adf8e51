//! Optional bearer-token authentication with two roles.
//!
//! `operator` may call Detect, Transform and the Get/List RPCs; `admin` may also change
//! state: PutWorkpiece, DeleteWorkpiece, Calibrate, ActivateCalibration. Health and
//! reflection stay open (probes and grpcurl need them). Tokens come from a TOML file:
//!
//! ```toml
//! [[token]]
//! name = "plc-cell-3"      # who, in the audit log
//! role = "operator"        # or "admin"
//! token = "a long random string"
//! ```
//!
//! Presented tokens are compared against every entry in constant time (per byte, no early
//! exit); tokens are never logged, only the entry's name.

use std::path::Path;
use std::sync::Arc;

use serde::Deserialize;
use tonic::Status;

/// What a caller may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Detect, Transform, Get/List.
    Operator,
    /// Everything, including changes to workpieces and calibrations.
    Admin,
}

/// The authenticated caller, put into the request's extensions for the audit log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    /// The token entry's name.
    pub name: String,
    /// Its role.
    pub role: Role,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TokenFile {
    token: Vec<TokenEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TokenEntry {
    name: String,
    role: Role,
    token: String,
}

/// The loaded token table.
pub struct Tokens {
    entries: Vec<(Caller, Vec<u8>)>,
}

impl std::fmt::Debug for Tokens {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the secrets.
        f.debug_struct("Tokens").field("names", &self.entries.iter().map(|e| &e.0.name).collect::<Vec<_>>()).finish()
    }
}

/// Shortest token accepted, bytes.
pub const MIN_TOKEN_LEN: usize = 16;

impl Tokens {
    /// Reads a tokens file; errors say which entry is wrong (never echoing a token).
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        Self::parse(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Parses tokens TOML.
    pub fn parse(text: &str) -> Result<Self, String> {
        let file: TokenFile = toml::from_str(text).map_err(|e| e.message().to_string())?;
        if file.token.is_empty() {
            return Err("no [[token]] entries".into());
        }
        let mut entries = Vec::new();
        for (i, t) in file.token.into_iter().enumerate() {
            if t.name.trim().is_empty() {
                return Err(format!("token[{i}].name is empty"));
            }
            if t.token.len() < MIN_TOKEN_LEN {
                return Err(format!("token[{i}] ({}) is shorter than {MIN_TOKEN_LEN} characters", t.name));
            }
            if entries.iter().any(|(c, _): &(Caller, Vec<u8>)| c.name == t.name) {
                return Err(format!("token[{i}].name `{}` appears twice", t.name));
            }
            entries.push((Caller { name: t.name, role: t.role }, t.token.into_bytes()));
        }
        Ok(Self { entries })
    }

    /// The caller a presented token belongs to. Every entry is compared in full.
    pub fn identify(&self, presented: &[u8]) -> Option<Caller> {
        let mut found: Option<&Caller> = None;
        for (caller, token) in &self.entries {
            if constant_time_eq(token, presented) {
                found = Some(caller);
            }
        }
        found.cloned()
    }
}

/// The tokens of `config.tokens_file`, or `None` when it names none (no authentication).
///
/// # Errors
/// The file cannot be read or an entry is wrong; the message names the entry.
pub fn load_tokens(config: &crate::config::ServiceConfig) -> Result<Option<Arc<Tokens>>, crate::ServeError> {
    match &config.tokens_file {
        Some(p) => Tokens::load(p)
            .map(|t| Some(Arc::new(t)))
            .map_err(|reason| crate::ServeError::Security { setting: "tokens_file", reason }),
        None => Ok(None),
    }
}

/// Byte-wise comparison whose time depends only on the lengths.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    let n = a.len().max(b.len());
    let mut diff = (a.len() ^ b.len()) as u8 | u8::from(a.len() != b.len());
    for i in 0..n {
        let x = a.get(i).copied().unwrap_or(0);
        let y = b.get(i).copied().unwrap_or(0);
        diff |= x ^ y;
    }
    std::hint::black_box(diff) == 0
}

/// The role a gRPC method needs, or `None` when it is open (health, reflection).
pub fn required_role(path: &str) -> Option<Role> {
    let method = path.strip_prefix("/grindvis.v1.VisionService/")?;
    Some(match method {
        "PutWorkpiece" | "DeleteWorkpiece" | "Calibrate" | "ActivateCalibration" => Role::Admin,
        _ => Role::Operator,
    })
}

/// The token of an `authorization` header value (`Bearer <token>`), for gRPC metadata and
/// HTTP headers alike.
pub fn bearer(authorization: &[u8]) -> Option<&[u8]> {
    authorization.strip_prefix(b"Bearer ").or_else(|| authorization.strip_prefix(b"bearer "))
}

/// Checks an `authorization` header value for a method path.
pub fn check(tokens: &Tokens, path: &str, authorization: Option<&[u8]>) -> Result<Option<Caller>, Status> {
    let Some(need) = required_role(path) else { return Ok(None) };
    let presented = authorization
        .and_then(bearer)
        .ok_or_else(|| Status::unauthenticated("missing `authorization: Bearer <token>` metadata"))?;
    let caller = tokens.identify(presented).ok_or_else(|| Status::unauthenticated("unknown token"))?;
    if caller.role < need {
        return Err(Status::permission_denied(format!(
            "`{}` has role {:?}; this RPC needs {:?}",
            caller.name, caller.role, need
        )));
    }
    Ok(Some(caller))
}

/// Tower layer enforcing [`check`] on every request (a no-op without tokens).
#[derive(Debug, Clone, Default)]
pub struct AuthLayer(pub Option<Arc<Tokens>>);

impl<S> tower::Layer<S> for AuthLayer {
    type Service = Auth<S>;
    fn layer(&self, inner: S) -> Auth<S> {
        Auth { inner, tokens: self.0.clone() }
    }
}

/// The service [`AuthLayer`] wraps.
#[derive(Debug, Clone)]
pub struct Auth<S> {
    inner: S,
    tokens: Option<Arc<Tokens>>,
}

use crate::compute::BoxFuture;

impl<S, B> tonic::codegen::Service<tonic::codegen::http::Request<B>> for Auth<S>
where
    S: tonic::codegen::Service<
        tonic::codegen::http::Request<B>,
        Response = tonic::codegen::http::Response<tonic::body::Body>,
    >,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = BoxFuture<Result<S::Response, S::Error>>;

    fn poll_ready(&mut self, cx: &mut std::task::Context<'_>) -> std::task::Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut req: tonic::codegen::http::Request<B>) -> Self::Future {
        if let Some(tokens) = &self.tokens {
            let auth = req.headers().get("authorization").map(|v| v.as_bytes());
            match check(tokens, req.uri().path(), auth) {
                Ok(Some(caller)) => {
                    req.extensions_mut().insert(caller);
                }
                Ok(None) => {}
                Err(status) => {
                    tracing::warn!(method = req.uri().path(), code = ?status.code(), "refused: {}", status.message());
                    return Box::pin(async move { Ok(status.into_http()) });
                }
            }
        }
        let fut = self.inner.call(req);
        Box::pin(fut)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = "[[token]]\nname = \"plc\"\nrole = \"operator\"\ntoken = \"operator-token-123456\"\n\
                        [[token]]\nname = \"eng\"\nrole = \"admin\"\ntoken = \"admin-token-abcdefgh\"\n";

    #[test]
    fn roles_and_codes() {
        let t = Tokens::parse(FILE).unwrap();
        let detect = "/grindvis.v1.VisionService/Detect";
        let calibrate = "/grindvis.v1.VisionService/Calibrate";
        assert_eq!(check(&t, detect, None).unwrap_err().code(), tonic::Code::Unauthenticated);
        assert_eq!(
            check(&t, detect, Some(b"Bearer nope-nope-nope-nope")).unwrap_err().code(),
            tonic::Code::Unauthenticated
        );
        assert_eq!(check(&t, detect, Some(b"Bearer operator-token-123456")).unwrap().unwrap().name, "plc");
        let e = check(&t, calibrate, Some(b"Bearer operator-token-123456")).unwrap_err();
        assert_eq!(e.code(), tonic::Code::PermissionDenied);
        assert!(!e.message().contains("operator-token"), "never echo the token");
        assert_eq!(check(&t, calibrate, Some(b"Bearer admin-token-abcdefgh")).unwrap().unwrap().role, Role::Admin);
        assert_eq!(check(&t, "/grpc.health.v1.Health/Check", None).unwrap(), None);
        assert!(!format!("{t:?}").contains("token-"), "Debug must not print secrets");
    }

    #[test]
    fn bad_files_are_refused() {
        assert!(Tokens::parse("[[token]]\nname = \"a\"\nrole = \"operator\"\ntoken = \"short\"\n").is_err());
        assert!(Tokens::parse("[[token]]\nname = \"a\"\nrole = \"root\"\ntoken = \"long-enough-token-xx\"\n").is_err());
        assert!(
            constant_time_eq(b"abc", b"abc") && !constant_time_eq(b"abc", b"abd") && !constant_time_eq(b"abc", b"ab")
        );
    }
}
