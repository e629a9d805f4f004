//! Who may use the console.
//!
//! - On loopback (the default) no token is asked, but the `Host` header must name this host
//!   (`localhost`, a loopback address or the listen address): a page of another site whose
//!   name was re-pointed at 127.0.0.1 (DNS rebinding) is refused.
//! - Beyond loopback, every request and WebSocket needs a session: the operator posts the
//!   token (read from the file named in the config) once on `/login` and gets a random
//!   session id in a cookie, `HttpOnly` and `SameSite=Strict`; the token never travels in a
//!   URL. Scripts may send `Authorization: Bearer TOKEN` instead.
//! - The WebSocket's `Origin` must be the page's own (`http://` or `https://` and the
//!   `Host`), or one of `console.allowed_origins`.
//! - Selections are rate-limited per client address (a token bucket).

use std::collections::{HashMap, HashSet};
use std::net::{IpAddr, SocketAddr};
use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

use axum::http::HeaderMap;
use axum::http::header::{AUTHORIZATION, COOKIE, HOST, ORIGIN};

/// The session cookie's name.
pub const SESSION_COOKIE: &str = "skyweave_session";
/// Shortest token accepted from the token file.
pub const MIN_TOKEN_LEN: usize = 16;

/// Reads the token file: its first line, trimmed, at least [`MIN_TOKEN_LEN`] characters.
pub fn read_token(path: &Path) -> Result<String, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read the token file {}: {e}", path.display()))?;
    let token = text.lines().next().unwrap_or("").trim().to_string();
    if token.len() < MIN_TOKEN_LEN {
        return Err(format!(
            "the token file {} holds {} characters on its first line; at least {MIN_TOKEN_LEN} \
             are needed (e.g. `head -c 24 /dev/urandom | base64 > {}`)",
            path.display(),
            token.len(),
            path.display()
        ));
    }
    Ok(token)
}

/// Equal in time independent of where the strings differ.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Why a request was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// No valid session or token (401).
    Unauthorized,
    /// Host or Origin not allowed (403).
    Forbidden,
}

/// The console's access rules (see the module doc).
#[derive(Debug)]
pub struct Access {
    token: Option<String>,
    listen: SocketAddr,
    allowed_origins: Vec<String>,
    sessions: Mutex<HashSet<String>>,
}

impl Access {
    /// Access for a console on `listen`; `token` is required when given.
    pub fn new(listen: SocketAddr, token: Option<String>, allowed_origins: Vec<String>) -> Self {
        Self {
            token,
            listen,
            allowed_origins,
            sessions: Mutex::new(HashSet::new()),
        }
    }

    pub fn needs_token(&self) -> bool {
        self.token.is_some()
    }

    /// Whether `given` is the token.
    pub fn token_ok(&self, given: &str) -> bool {
        self.token
            .as_deref()
            .is_some_and(|t| same(t.as_bytes(), given.as_bytes()))
    }

    /// A new session after a good token.
    pub fn new_session(&self) -> String {
        let id: [u8; 16] = rand::random();
        let id: String = id.iter().map(|b| format!("{b:02x}")).collect();
        if let Ok(mut s) = self.sessions.lock() {
            s.insert(id.clone());
        }
        id
    }

    fn session_ok(&self, headers: &HeaderMap) -> bool {
        let Ok(sessions) = self.sessions.lock() else {
            return false;
        };
        headers
            .get_all(COOKIE)
            .iter()
            .filter_map(|v| v.to_str().ok())
            .flat_map(cookie::Cookie::split_parse)
            .filter_map(Result::ok)
            .any(|c| c.name() == SESSION_COOKIE && sessions.contains(c.value()))
    }

    fn bearer_ok(&self, headers: &HeaderMap) -> bool {
        headers
            .get(AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .is_some_and(|t| self.token_ok(t.trim()))
    }

    /// Whether `host` (a `Host` header) names this console on loopback.
    fn host_is_local(&self, host: &str) -> bool {
        let name = match host.rsplit_once(':') {
            Some((n, p)) if p.chars().all(|c| c.is_ascii_digit()) => n,
            _ => host,
        };
        let name = name.trim_start_matches('[').trim_end_matches(']');
        name.eq_ignore_ascii_case("localhost")
            || name
                .parse::<IpAddr>()
                .is_ok_and(|ip| ip.is_loopback() || ip == self.listen.ip())
    }

    /// Any request: Host on loopback, session or token beyond it.
    pub fn check(&self, headers: &HeaderMap) -> Result<(), Refusal> {
        if !self.needs_token() {
            let host = headers.get(HOST).and_then(|v| v.to_str().ok());
            return match host {
                Some(h) if self.host_is_local(h) => Ok(()),
                _ => Err(Refusal::Forbidden),
            };
        }
        if self.session_ok(headers) || self.bearer_ok(headers) {
            Ok(())
        } else {
            Err(Refusal::Unauthorized)
        }
    }

    /// The WebSocket: [`check`](Self::check), then an `Origin` of the page's own or an
    /// allowed one.
    pub fn check_ws(&self, headers: &HeaderMap) -> Result<(), Refusal> {
        self.check(headers)?;
        let host = headers.get(HOST).and_then(|v| v.to_str().ok());
        let origin = headers.get(ORIGIN).and_then(|v| v.to_str().ok());
        match (origin, host) {
            (Some(o), Some(h))
                if o == format!("http://{h}")
                    || o == format!("https://{h}")
                    || self.allowed_origins.iter().any(|a| a == o) =>
            {
                Ok(())
            }
            _ => Err(Refusal::Forbidden),
        }
    }
}

/// A token bucket per client address: `rate` selections a second, bursts of `2 * rate`.
#[derive(Debug)]
pub struct RateLimit {
    rate: f64,
    buckets: Mutex<HashMap<IpAddr, (f64, Instant)>>,
}

impl RateLimit {
    pub fn new(rate: f64) -> Self {
        Self {
            rate,
            buckets: Mutex::new(HashMap::new()),
        }
    }

    /// Whether `client` may send one more now.
    pub fn allow(&self, client: IpAddr, now: Instant) -> bool {
        let Ok(mut b) = self.buckets.lock() else {
            return false;
        };
        let burst = (2.0 * self.rate).max(1.0);
        let (tokens, at) = b.entry(client).or_insert((burst, now));
        let refill = now.saturating_duration_since(*at).as_secs_f64() * self.rate;
        *tokens = (*tokens + refill).min(burst);
        *at = now;
        if *tokens >= 1.0 {
            *tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;
    use std::time::Duration;

    fn headers(pairs: &[(axum::http::HeaderName, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.append(k.clone(), HeaderValue::from_str(v).unwrap());
        }
        h
    }

    #[test]
    fn loopback_needs_a_local_host_and_the_pages_own_origin() {
        let a = Access::new("127.0.0.1:8080".parse().unwrap(), None, vec![]);
        assert_eq!(a.check(&headers(&[(HOST, "127.0.0.1:8080")])), Ok(()));
        assert_eq!(a.check(&headers(&[(HOST, "localhost:8080")])), Ok(()));
        assert_eq!(a.check(&headers(&[(HOST, "[::1]:8080")])), Ok(()));
        assert_eq!(
            a.check(&headers(&[(HOST, "evil.example:8080")])),
            Err(Refusal::Forbidden),
            "DNS rebinding"
        );
        let ws = |origin: &str| a.check_ws(&headers(&[(HOST, "127.0.0.1:8080"), (ORIGIN, origin)]));
        assert_eq!(ws("http://127.0.0.1:8080"), Ok(()));
        assert_eq!(ws("http://evil.example"), Err(Refusal::Forbidden));
        assert_eq!(ws("http://127.0.0.1:8081"), Err(Refusal::Forbidden));
        assert_eq!(
            a.check_ws(&headers(&[(HOST, "127.0.0.1:8080")])),
            Err(Refusal::Forbidden),
            "no origin"
        );
    }

    #[test]
    fn beyond_loopback_a_session_or_the_token_is_needed() {
        let token = "0123456789abcdef0123";
        let a = Access::new(
            "10.0.0.2:8080".parse().unwrap(),
            Some(token.into()),
            vec!["https://proxy.example".into()],
        );
        let host = (HOST, "10.0.0.2:8080");
        assert_eq!(
            a.check(&headers(std::slice::from_ref(&host))),
            Err(Refusal::Unauthorized)
        );
        assert!(!a.token_ok("0123456789abcdef012"));
        assert!(a.token_ok(token));
        let sid = a.new_session();
        let cookie = format!("other=1; {SESSION_COOKIE}={sid}");
        assert_eq!(
            a.check(&headers(&[host.clone(), (COOKIE, &cookie)])),
            Ok(())
        );
        let forged = format!("{SESSION_COOKIE}=00{}", &sid[2..]);
        assert_eq!(
            a.check(&headers(&[host.clone(), (COOKIE, &forged)])),
            Err(Refusal::Unauthorized)
        );
        let bearer = format!("Bearer {token}");
        assert_eq!(
            a.check(&headers(&[host.clone(), (AUTHORIZATION, &bearer)])),
            Ok(())
        );
        let ok_ws = |o: &str| a.check_ws(&headers(&[host.clone(), (COOKIE, &cookie), (ORIGIN, o)]));
        assert_eq!(ok_ws("http://10.0.0.2:8080"), Ok(()));
        assert_eq!(ok_ws("https://proxy.example"), Ok(()));
        assert_eq!(ok_ws("http://10.0.0.3:8080"), Err(Refusal::Forbidden));
    }

    #[test]
    fn the_token_file_must_hold_a_long_enough_token() {
        let dir = std::env::temp_dir().join(format!("console-token-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("token");
        std::fs::write(&p, "short\n").unwrap();
        assert!(read_token(&p).unwrap_err().contains("at least 16"));
        std::fs::write(&p, "  0123456789abcdefXYZ  \nignored\n").unwrap();
        assert_eq!(read_token(&p).unwrap(), "0123456789abcdefXYZ");
        assert!(
            read_token(&dir.join("missing"))
                .unwrap_err()
                .contains("missing")
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn selections_are_rate_limited_per_client() {
        let r = RateLimit::new(2.0);
        let t0 = Instant::now();
        let a: IpAddr = "10.0.0.1".parse().unwrap();
        let b: IpAddr = "10.0.0.2".parse().unwrap();
        let allowed = (0..10).filter(|_| r.allow(a, t0)).count();
        assert_eq!(allowed, 4, "a burst of twice the rate");
        assert!(r.allow(b, t0), "another client has its own bucket");
        assert!(!r.allow(a, t0 + Duration::from_millis(100)));
        assert!(
            r.allow(a, t0 + Duration::from_millis(600)),
            "refilled at 2/s"
        );
    }
}
