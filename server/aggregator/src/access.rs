//! Who may do what: the four roles, named tokens (only their SHA-256 is stored; the secret is
//! shown once), the dashboard's login sessions (the cookie holds a session id, never a token),
//! the failed-login limiter, and the table of what each route needs, which the HTTP layer
//! (`auth.rs`) enforces and the role tests walk.

use std::collections::{HashMap, VecDeque};
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use ring::digest;
use ring::rand::{SecureRandom, SystemRandom};
use serde::Serialize;
use subtle::ConstantTimeEq;
use thiserror::Error;

use crate::storage::{Storage, TokenRow};

/// Shortest accepted token, characters (the old `--token` included).
pub const MIN_TOKEN_CHARS: usize = 16;
/// How long a dashboard login lasts.
pub const LOGIN_TTL: Duration = Duration::from_secs(12 * 3600);
/// Most dashboard logins held at once; the oldest goes first.
pub const MAX_LOGINS: usize = 1024;
/// Failed logins (wrong tokens) one address may make in [`FAILURE_WINDOW`] before it must wait.
pub const MAX_FAILURES: usize = 10;
/// The failed-login window.
pub const FAILURE_WINDOW: Duration = Duration::from_secs(60);
/// Most addresses the failed-login limiter remembers.
const MAX_FAILING_PEERS: usize = 4096;

/// What a token may do. `viewer` reads; `operator` also records, marks spray and runs wand
/// calibrations; `admin` also applies and deletes calibrations, deletes sessions and manages
/// markers, tools, tokens and the audit log; `node` only streams, as its node names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Viewer,
    Operator,
    Admin,
    Node,
}

impl Role {
    pub const ALL: [Role; 4] = [Role::Viewer, Role::Operator, Role::Admin, Role::Node];

    pub fn as_str(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Operator => "operator",
            Role::Admin => "admin",
            Role::Node => "node",
        }
    }

    pub fn parse(text: &str) -> Result<Self, AccessError> {
        Self::ALL
            .into_iter()
            .find(|r| r.as_str() == text)
            .ok_or_else(|| {
                AccessError::Invalid(format!(
                    "role {text:?} is none of viewer, operator, admin, node"
                ))
            })
    }

    /// Whether this role may do what a route needs.
    pub fn allows(self, need: Need) -> bool {
        match need {
            Need::SignedIn => true,
            Need::Viewer => matches!(self, Role::Viewer | Role::Operator | Role::Admin),
            Need::Operator => matches!(self, Role::Operator | Role::Admin),
            Need::Admin => self == Role::Admin,
            // The old single `--token` is admin, and nodes set up with it keep streaming.
            Need::Ingest => matches!(self, Role::Node | Role::Admin),
        }
    }
}

/// What a route needs of its caller.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Need {
    /// Any valid token (who am I, log out).
    SignedIn,
    Viewer,
    Operator,
    Admin,
    /// `/ws/ingest`: a node token (for the hello's node name) or admin.
    Ingest,
}

impl Need {
    /// The least role that has it, for error messages.
    pub fn least_role(self) -> &'static str {
        match self {
            Need::SignedIn | Need::Viewer => "viewer",
            Need::Operator => "operator",
            Need::Admin => "admin",
            Need::Ingest => "node",
        }
    }
}

/// Every route (method, path as the router names it) and what it needs. A route missing here
/// needs admin (deny by default); `tests/roles.rs` walks this table against a real aggregator
/// and checks it against the router's sources.
pub const ROUTES: &[(&str, &str, Need)] = &[
    ("GET", "/api/whoami", Need::SignedIn),
    ("POST", "/api/logout", Need::SignedIn),
    ("GET", "/api/nodes", Need::Viewer),
    ("GET", "/api/nodes/{name}/preview.jpg", Need::Viewer),
    ("GET", "/api/markers", Need::Viewer),
    ("PUT", "/api/markers", Need::Admin),
    ("GET", "/api/sessions", Need::Viewer),
    ("POST", "/api/sessions", Need::Operator),
    ("GET", "/api/sessions/{id}", Need::Viewer),
    ("DELETE", "/api/sessions/{id}", Need::Admin),
    ("POST", "/api/sessions/{id}/stop", Need::Operator),
    ("POST", "/api/sessions/{id}/refuse", Need::Operator),
    ("GET", "/api/sessions/{id}/events", Need::Viewer),
    ("POST", "/api/sessions/{id}/events", Need::Operator),
    ("GET", "/api/sessions/{id}/path.csv", Need::Viewer),
    ("GET", "/api/sessions/{id}/export", Need::Viewer),
    ("GET", "/api/sessions/{id}/compare", Need::Viewer),
    ("GET", "/api/sessions/{id}/robot-check", Need::Viewer),
    ("GET", "/api/sessions/{id}/mesh", Need::Viewer),
    ("PUT", "/api/sessions/{id}/mesh", Need::Operator),
    ("GET", "/api/sessions/{id}/film", Need::Viewer),
    ("GET", "/api/robots", Need::Viewer),
    ("GET", "/api/calibrations", Need::Viewer),
    ("GET", "/api/calibrations/wand", Need::Viewer),
    ("POST", "/api/calibrations/wand/start", Need::Operator),
    ("POST", "/api/calibrations/wand/stop", Need::Operator),
    ("POST", "/api/calibrations/wand/cancel", Need::Operator),
    ("GET", "/api/calibrations/robot/points", Need::Viewer),
    ("POST", "/api/calibrations/robot/points", Need::Admin),
    ("DELETE", "/api/calibrations/robot/points", Need::Admin),
    ("POST", "/api/calibrations/robot/solve", Need::Admin),
    ("POST", "/api/calibrations/floor", Need::Admin),
    ("POST", "/api/calibrations/{id}/refine", Need::Admin),
    ("GET", "/api/calibrations/{id}", Need::Viewer),
    ("POST", "/api/calibrations/{id}/apply", Need::Admin),
    ("GET", "/api/tools", Need::Viewer),
    ("PUT", "/api/tools/{name}", Need::Admin),
    ("DELETE", "/api/tools/{name}", Need::Admin),
    ("POST", "/api/tools/{name}/define", Need::Admin),
    ("POST", "/api/tools/{name}/pivot/start", Need::Admin),
    ("POST", "/api/tools/{name}/pivot/stop", Need::Admin),
    ("POST", "/api/tools/{name}/aim/start", Need::Admin),
    ("POST", "/api/tools/{name}/aim/stop", Need::Admin),
    ("GET", "/api/tokens", Need::Admin),
    ("POST", "/api/tokens", Need::Admin),
    ("DELETE", "/api/tokens/{name}", Need::Admin),
    ("GET", "/api/audit", Need::Admin),
    ("GET", "/api/version", Need::SignedIn),
    ("GET", "/api/openapi.json", Need::SignedIn),
    ("GET", "/ws/live", Need::Viewer),
    ("GET", "/ws/ingest", Need::Ingest),
];

/// What a request to `path` (the router's template) with `method` needs. Unknown paths under
/// `/api` and `/ws` (the router's `{*rest}` fallbacks) answer 404 to anyone signed in.
pub fn need(method: &str, path: &str) -> Need {
    let method = if method == "HEAD" { "GET" } else { method };
    ROUTES
        .iter()
        .find(|(m, p, _)| *m == method && *p == path)
        .map(|&(_, _, need)| need)
        .unwrap_or(if path.ends_with("{*rest}") {
            Need::SignedIn
        } else {
            Need::Admin
        })
}

/// Who is asking: a token's name and role (node tokens with their node names).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, utoipa::ToSchema)]
pub struct Principal {
    pub name: String,
    pub role: Role,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nodes: Option<Vec<String>>,
}

impl Principal {
    /// The `--token` of old: admin.
    pub fn configured_admin() -> Self {
        Self {
            name: "admin".into(),
            role: Role::Admin,
            nodes: None,
        }
    }

    /// Everyone, when no token is configured (loopback only).
    pub fn anonymous() -> Self {
        Self {
            name: "anonymous".into(),
            role: Role::Admin,
            nodes: None,
        }
    }

    /// Whether this caller may stream as node `node`.
    pub fn may_ingest_as(&self, node: &str) -> bool {
        match self.role {
            Role::Admin => true,
            Role::Node => self
                .nodes
                .as_ref()
                .is_some_and(|names| names.iter().any(|n| n == node)),
            _ => false,
        }
    }
}

/// Why an access operation failed.
#[derive(Debug, Error)]
pub enum AccessError {
    #[error("{0}")]
    Invalid(String),
    #[error("a token named {0:?} exists already (revoked tokens keep their names)")]
    Exists(String),
    #[error("no token named {0:?}")]
    NoSuchToken(String),
    #[error("storage: {0}")]
    Storage(#[from] crate::storage::StorageError),
}

/// Checks a token's text (`--token` or a login): long enough, printable, no spaces.
pub fn check_secret(secret: &str) -> Result<(), AccessError> {
    if secret.chars().count() < MIN_TOKEN_CHARS {
        return Err(AccessError::Invalid(format!(
            "a token must be at least {MIN_TOKEN_CHARS} characters long (got {})",
            secret.chars().count()
        )));
    }
    if !secret.chars().all(|c| c.is_ascii_graphic()) {
        return Err(AccessError::Invalid(
            "a token may hold only printable ASCII characters, without spaces".into(),
        ));
    }
    Ok(())
}

/// Checks what a new named token would be: its name, and node names for (only) node tokens.
pub fn check_new_token(name: &str, role: Role, nodes: &[String]) -> Result<(), AccessError> {
    boothcap_protocol::check_name("token name", name).map_err(AccessError::Invalid)?;
    if ["admin", "anonymous"].contains(&name) {
        return Err(AccessError::Invalid(format!(
            "token name {name:?} is reserved (the --token and the tokenless caller)"
        )));
    }
    match (role, nodes.is_empty()) {
        (Role::Node, true) => Err(AccessError::Invalid(
            "a node token needs the node names it may stream as (e.g. nodes: [\"cam1\"])".into(),
        )),
        (Role::Node, false) => nodes.iter().try_for_each(|n| {
            boothcap_protocol::check_name("node name", n).map_err(AccessError::Invalid)
        }),
        (_, false) => Err(AccessError::Invalid(format!(
            "only node tokens have node names (this one is {})",
            role.as_str()
        ))),
        (_, true) => Ok(()),
    }
}

/// Hex of `len` random bytes from the system's generator.
fn random_hex(len: usize) -> String {
    let mut bytes = vec![0u8; len];
    SystemRandom::new()
        .fill(&mut bytes)
        .expect("the system random generator works");
    hex(&bytes)
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A new token's secret: `bct_` and 192 random bits.
pub fn new_secret() -> String {
    format!("bct_{}", random_hex(24))
}

/// The hex SHA-256 of a secret, as stored (a token's secret has 192 random bits, so a fast
/// hash is enough: there is nothing to guess from it).
pub fn secret_sha256(secret: &str) -> String {
    hex(digest::digest(&digest::SHA256, secret.as_bytes()).as_ref())
}

struct Login {
    principal: Principal,
    expires: Instant,
}

/// The dashboard's logins: a random session id (the cookie) to the principal that logged in.
/// Held in memory: a restart signs everyone out.
#[derive(Default)]
pub struct Logins {
    by_id_sha: Mutex<HashMap<String, Login>>,
}

impl std::fmt::Debug for Logins {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Logins").finish_non_exhaustive()
    }
}

impl Logins {
    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<String, Login>> {
        self.by_id_sha.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Starts a login and returns its session id.
    pub fn start(&self, principal: Principal) -> String {
        let id = random_hex(32);
        let now = Instant::now();
        let mut map = self.lock();
        map.retain(|_, l| l.expires > now);
        if map.len() >= MAX_LOGINS
            && let Some(oldest) = map
                .iter()
                .min_by_key(|(_, l)| l.expires)
                .map(|(k, _)| k.clone())
        {
            map.remove(&oldest);
        }
        map.insert(
            secret_sha256(&id),
            Login {
                principal,
                expires: now + LOGIN_TTL,
            },
        );
        id
    }

    /// The principal of a live session id.
    pub fn get(&self, id: &str) -> Option<Principal> {
        let map = self.lock();
        map.get(&secret_sha256(id))
            .filter(|l| l.expires > Instant::now())
            .map(|l| l.principal.clone())
    }

    /// Ends one login.
    pub fn end(&self, id: &str) {
        self.lock().remove(&secret_sha256(id));
    }

    /// Ends every login made with the token `name` (it was revoked).
    pub fn end_all_of(&self, name: &str) {
        self.lock().retain(|_, l| l.principal.name != name);
    }
}

/// Failed logins per address: past [`MAX_FAILURES`] in [`FAILURE_WINDOW`], an address is
/// refused (even with a right token) until its oldest failure leaves the window.
#[derive(Default)]
pub struct FailedLogins {
    by_peer: Mutex<HashMap<IpAddr, VecDeque<Instant>>>,
}

impl std::fmt::Debug for FailedLogins {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FailedLogins").finish_non_exhaustive()
    }
}

impl FailedLogins {
    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<IpAddr, VecDeque<Instant>>> {
        self.by_peer.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// How long `peer` must still wait, if it is blocked.
    pub fn blocked(&self, peer: IpAddr, now: Instant) -> Option<Duration> {
        let mut map = self.lock();
        let times = map.get_mut(&peer)?;
        while times
            .front()
            .is_some_and(|t| now.duration_since(*t) >= FAILURE_WINDOW)
        {
            times.pop_front();
        }
        if times.is_empty() {
            map.remove(&peer);
            return None;
        }
        (times.len() >= MAX_FAILURES)
            .then(|| FAILURE_WINDOW.saturating_sub(now.duration_since(times[0])))
    }

    /// Counts one failure of `peer`; returns its failures in the window.
    pub fn failed(&self, peer: IpAddr, now: Instant) -> usize {
        let mut map = self.lock();
        if map.len() >= MAX_FAILING_PEERS && !map.contains_key(&peer) {
            map.retain(|_, t| {
                t.back()
                    .is_some_and(|t| now.duration_since(*t) < FAILURE_WINDOW)
            });
            if map.len() >= MAX_FAILING_PEERS {
                // Under a spray of addresses, forget the quietest one.
                if let Some(oldest) = map
                    .iter()
                    .min_by_key(|(_, t)| t.back().copied())
                    .map(|(k, _)| *k)
                {
                    map.remove(&oldest);
                }
            }
        }
        let times = map.entry(peer).or_default();
        times.push_back(now);
        while times.len() > MAX_FAILURES {
            times.pop_front();
        }
        times.len()
    }
}

/// A stored token's principal (`None` for a row whose role this build does not know).
pub fn principal_of(row: &TokenRow) -> Option<Principal> {
    Some(Principal {
        name: row.name.clone(),
        role: Role::parse(&row.role).ok()?,
        nodes: row.nodes.clone(),
    })
}

/// Creates a named token and returns its secret (shown this once; only its hash is kept).
pub async fn create_token(
    storage: &Storage,
    name: &str,
    role: Role,
    nodes: &[String],
) -> Result<(String, TokenRow), AccessError> {
    check_new_token(name, role, nodes)?;
    let secret = new_secret();
    let now = crate::now_ns();
    let nodes = (role == Role::Node).then_some(nodes);
    if !storage
        .create_token(name, role.as_str(), nodes, &secret_sha256(&secret), now)
        .await?
    {
        return Err(AccessError::Exists(name.into()));
    }
    let row = TokenRow {
        name: name.into(),
        role: role.as_str().into(),
        nodes: nodes.map(<[String]>::to_vec),
        created_ns: now,
        last_used_ns: None,
        revoked_ns: None,
    };
    Ok((secret, row))
}

/// Revokes a named token (its dashboard logins end on their next request).
pub async fn revoke_token(storage: &Storage, name: &str) -> Result<(), AccessError> {
    if storage.revoke_token(name, crate::now_ns()).await? {
        Ok(())
    } else {
        Err(AccessError::NoSuchToken(name.into()))
    }
}

/// Whether requests need a token: one is configured (`--token`) or a named one is live.
pub async fn required(storage: &Storage, configured: Option<&str>) -> Result<bool, AccessError> {
    Ok(configured.is_some() || storage.has_live_tokens().await?)
}

/// The principal a secret names: the configured `--token` (admin) or a live named token.
pub async fn by_secret(
    storage: &Storage,
    configured: Option<&str>,
    secret: &str,
) -> Result<Option<Principal>, AccessError> {
    if configured.is_some_and(|t| bool::from(t.as_bytes().ct_eq(secret.as_bytes()))) {
        return Ok(Some(Principal::configured_admin()));
    }
    let row = storage
        .use_token(&secret_sha256(secret), crate::now_ns())
        .await?;
    Ok(row.as_ref().and_then(principal_of))
}

/// A login's principal as it stands now: `None` once its named token was revoked (by the
/// dashboard or by `boothcap token revoke` on the data dir).
pub async fn still_valid(
    storage: &Storage,
    principal: Principal,
) -> Result<Option<Principal>, AccessError> {
    if principal == Principal::configured_admin() {
        return Ok(Some(principal));
    }
    let row = storage.live_token(&principal.name).await?;
    Ok(row.as_ref().and_then(principal_of))
}

/// The access state of a running aggregator.
#[derive(Debug, Default)]
pub struct Access {
    pub logins: Logins,
    pub failures: FailedLogins,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roles_allow_their_table() {
        use Need::*;
        let table = [
            (Role::Viewer, [true, true, false, false, false]),
            (Role::Operator, [true, true, true, false, false]),
            (Role::Admin, [true, true, true, true, true]),
            (Role::Node, [true, false, false, false, true]),
        ];
        for (role, want) in table {
            let got = [SignedIn, Viewer, Operator, Admin, Ingest].map(|n| role.allows(n));
            assert_eq!(got, want, "{role:?}");
        }
    }

    #[test]
    fn unknown_routes_need_admin_and_head_is_get() {
        assert_eq!(need("HEAD", "/api/sessions"), Need::Viewer);
        assert_eq!(need("PATCH", "/api/sessions"), Need::Admin);
        assert_eq!(need("POST", "/api/new-thing"), Need::Admin);
        assert_eq!(need("POST", "/api/{*rest}"), Need::SignedIn);
        let mut seen = std::collections::HashSet::new();
        for (m, p, _) in ROUTES {
            assert!(seen.insert((m, p)), "{m} {p} listed twice");
        }
    }

    #[test]
    fn secrets_are_checked_hashed_and_random() {
        assert!(check_secret("short").is_err());
        assert!(check_secret("sixteen chars ok").is_err(), "space");
        assert!(check_secret("sixteen-chars-ok").is_ok());
        let (a, b) = (new_secret(), new_secret());
        assert_ne!(a, b);
        assert!(check_secret(&a).is_ok());
        assert_eq!(secret_sha256("abc").len(), 64);
        assert_eq!(
            secret_sha256("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn new_tokens_are_checked() {
        let none: &[String] = &[];
        let cams = ["cam1".to_owned()];
        assert!(check_new_token("ci-puller", Role::Viewer, none).is_ok());
        assert!(check_new_token("cam1-host", Role::Node, &cams).is_ok());
        assert!(check_new_token("cam1-host", Role::Node, none).is_err());
        assert!(check_new_token("viewer", Role::Viewer, &cams).is_err());
        assert!(check_new_token("admin", Role::Admin, none).is_err());
        assert!(check_new_token("a b", Role::Viewer, none).is_err());
        assert!(check_new_token("x", Role::Node, &["bad name".to_owned()]).is_err());
    }

    #[test]
    fn node_principals_ingest_only_as_their_names() {
        let node = Principal {
            name: "cam1-host".into(),
            role: Role::Node,
            nodes: Some(vec!["cam1".into()]),
        };
        assert!(node.may_ingest_as("cam1"));
        assert!(!node.may_ingest_as("cam2"));
        assert!(Principal::configured_admin().may_ingest_as("cam2"));
        let viewer = Principal {
            role: Role::Viewer,
            nodes: None,
            ..node
        };
        assert!(!viewer.may_ingest_as("cam1"));
    }

    #[test]
    fn logins_expire_end_and_end_with_their_token() {
        let logins = Logins::default();
        let id = logins.start(Principal::configured_admin());
        assert_eq!(logins.get(&id), Some(Principal::configured_admin()));
        assert_eq!(logins.get("not-a-session"), None);
        logins.end_all_of("admin");
        assert_eq!(logins.get(&id), None);
        let id = logins.start(Principal::configured_admin());
        logins.end(&id);
        assert_eq!(logins.get(&id), None);
    }

    #[test]
    fn failed_logins_block_an_address_for_the_window() {
        let f = FailedLogins::default();
        let peer: IpAddr = "10.0.0.9".parse().expect("ip");
        let other: IpAddr = "10.0.0.8".parse().expect("ip");
        let t0 = Instant::now();
        for i in 0..MAX_FAILURES {
            assert_eq!(f.blocked(peer, t0), None, "after {i}");
            f.failed(peer, t0 + Duration::from_millis(i as u64));
        }
        let wait = f
            .blocked(peer, t0 + Duration::from_secs(1))
            .expect("blocked");
        assert!(
            wait > Duration::from_secs(58) && wait <= FAILURE_WINDOW,
            "{wait:?}"
        );
        assert_eq!(f.blocked(other, t0), None);
        assert_eq!(
            f.blocked(peer, t0 + FAILURE_WINDOW + Duration::from_secs(1)),
            None
        );
    }
}
