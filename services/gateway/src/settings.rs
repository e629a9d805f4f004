//! The `[gateway]` section of the deployment config: this site's name, the Zenoh endpoints,
//! which topics go out and which come in, the queues, frames, TLS and user/password files.

use std::path::PathBuf;

use ipc_types::DeploymentConfig;
use ipc_types::section::Section;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::topics::{Kind, Pattern};

/// Zenoh's modes.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Connects to the listed peers and accepts them (two sites, no router).
    #[default]
    Peer,
    /// Connects to a router only.
    Client,
    /// Routes for others (a site that clients reach).
    Router,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// The gateway between this site's fabric and Zenoh.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct GatewayConfig {
    /// This site's name in key expressions (`skyweave/<site>/...`).
    pub site: String,
    /// Zenoh's mode.
    pub mode: Mode,
    /// Zenoh endpoints to listen on: `tcp/ADDR:PORT` or `tls/ADDR:PORT`.
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to.
    pub connect: Vec<String>,
    /// Local topics published to Zenoh (`drone/*/targets`, `global/tracks`, `health/*`).
    pub out: Vec<String>,
    /// Remote topics republished on the local fabric under the same names.
    #[serde(rename = "in")]
    pub inbound: Vec<String>,
    /// Sites whose messages `in` takes (empty: every other site).
    pub from: Vec<String>,
    /// This site's own drones, announced to the other sites; `None`: every `[[drone]]` when
    /// `out` has a per-drone topic, else none.
    pub drones: Option<Vec<u32>>,
    /// Messages waiting for Zenoh; one more is dropped and counted (`out_dropped`).
    #[schemars(range(min = 1, max = 65_536))]
    pub out_queue: usize,
    /// Messages from Zenoh waiting for the local fabric; one more is dropped (`in_dropped`).
    #[schemars(range(min = 1, max = 65_536))]
    pub in_queue: usize,
    /// A message that took this much longer than the quickest of its site lately is stale
    /// and dropped (`in_stale`; held back by a cut link), ms.
    #[schemars(range(min = 1, max = 60_000))]
    pub in_max_delay_ms: u64,
    /// At start, how long to wait for the other sites' drone lists, ms.
    #[schemars(range(max = 60_000))]
    pub discover_ms: u64,
    /// Frames out: downscaled to this width (aspect kept), JPEG.
    #[schemars(range(min = 16, max = 4096))]
    pub frame_width: u32,
    /// JPEG quality of frames out, 1..=100.
    #[schemars(range(min = 1, max = 100))]
    pub frame_quality: u8,
    /// At most this many frames a second per drone go out.
    #[schemars(range(min = 0.01, max = 60.0))]
    pub frame_rate_hz: f64,
    /// TLS: the CA certificate (PEM) that signs every site's certificate.
    pub tls_root_ca: Option<PathBuf>,
    /// TLS: this site's certificate (PEM), for listening and connecting.
    pub tls_cert: Option<PathBuf>,
    /// TLS: this site's private key (PEM).
    pub tls_key: Option<PathBuf>,
    /// TLS: check the listening peer's certificate names the address connected to.
    pub tls_verify_name: bool,
    /// User/password authentication: a file of one line `user:password` this site presents.
    pub credentials: Option<PathBuf>,
    /// User/password authentication: a file of lines `user:password` accepted from peers.
    pub users: Option<PathBuf>,
}

impl Default for GatewayConfig {
    fn default() -> Self {
        Self {
            site: String::new(),
            mode: Mode::Peer,
            listen: Vec::new(),
            connect: Vec::new(),
            out: Vec::new(),
            inbound: Vec::new(),
            from: Vec::new(),
            drones: None,
            out_queue: 256,
            in_queue: 256,
            in_max_delay_ms: 500,
            discover_ms: 1000,
            frame_width: 320,
            frame_quality: 75,
            frame_rate_hz: 2.0,
            tls_root_ca: None,
            tls_cert: None,
            tls_key: None,
            tls_verify_name: true,
            credentials: None,
            users: None,
        }
    }
}

/// Most characters of a site name (a remote unit's health name is `unit@site`, 32 at most).
pub const MAX_SITE_LEN: usize = 12;

/// A site name: 1..=[`MAX_SITE_LEN`] of `a-z`, `0-9`, `_`, `-`.
pub fn check_site(key: &str, site: &str) -> Result<(), (String, String)> {
    let ok = !site.is_empty()
        && site.len() <= MAX_SITE_LEN
        && (site.bytes())
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || b"_-".contains(&c));
    if ok {
        Ok(())
    } else {
        Err((
            key.into(),
            format!("{site:?} must be 1 to {MAX_SITE_LEN} of a-z, 0-9, '_' or '-'"),
        ))
    }
}

/// A Zenoh endpoint: `tcp/` or `tls/`, then `HOST:PORT`.
fn check_endpoint(key: &str, e: &str) -> Result<bool, (String, String)> {
    let (proto, addr) = e.split_once('/').unwrap_or(("", e));
    let tls = match proto {
        "tcp" => false,
        "tls" => true,
        _ => {
            return Err((
                key.into(),
                format!("{e:?}: an endpoint is tcp/HOST:PORT or tls/HOST:PORT"),
            ));
        }
    };
    let port = addr.rsplit_once(':').map(|(h, p)| (h, p.parse::<u16>()));
    match port {
        Some((host, Ok(_))) if !host.is_empty() => Ok(tls),
        _ => Err((key.into(), format!("{e:?}: the address must be HOST:PORT"))),
    }
}

impl GatewayConfig {
    /// The parsed `out` patterns.
    pub fn out_patterns(&self) -> Vec<Pattern> {
        self.out
            .iter()
            .filter_map(|s| Pattern::parse(s).ok())
            .collect()
    }

    /// The parsed `in` patterns.
    pub fn in_patterns(&self) -> Vec<Pattern> {
        (self.inbound.iter())
            .filter_map(|s| Pattern::parse(s).ok())
            .collect()
    }

    /// This site's own drones: `drones`, else every `[[drone]]` when a per-drone topic goes
    /// out (other than the operator's `select`, which goes to the drones' site), else none.
    pub fn own_drones(&self, cfg: &DeploymentConfig) -> Vec<u32> {
        if let Some(d) = &self.drones {
            let mut d = d.clone();
            d.sort_unstable();
            d.dedup();
            return d;
        }
        let per_drone = (self.out_patterns().iter())
            .any(|p| matches!(p, Pattern::Drone(_, k) if *k != Kind::Select));
        if per_drone {
            cfg.drones.iter().map(|d| d.id).collect()
        } else {
            Vec::new()
        }
    }

    /// Whether TLS is configured (every `tls/` endpoint needs it).
    pub fn tls(&self) -> bool {
        self.tls_root_ca.is_some()
    }

    /// Whether user/password authentication is configured.
    pub fn auth(&self) -> bool {
        self.credentials.is_some()
    }

    fn validate_topics(&self, cfg: &DeploymentConfig) -> Result<(), (String, String)> {
        let ids: Vec<u32> = cfg.drones.iter().map(|d| d.id).collect();
        for (key, list) in [("out", &self.out), ("in", &self.inbound)] {
            for (i, s) in list.iter().enumerate() {
                let key = format!("{key}[{i}]");
                let p = Pattern::parse(s).map_err(|e| (key.clone(), e))?;
                if let Pattern::Drone(Some(d), _) = p
                    && !ids.contains(&d)
                {
                    return Err((key, format!("{s:?}: no [[drone]] with id {d}")));
                }
                if list[..i].iter().any(|o| o == s) {
                    return Err((key, format!("{s:?} is listed twice")));
                }
            }
        }
        if let Some(d) = &self.drones {
            for (i, id) in d.iter().enumerate() {
                if !ids.contains(id) {
                    return Err((format!("drones[{i}]"), format!("no [[drone]] with id {id}")));
                }
            }
        }
        Ok(())
    }

    fn validate_link(&self) -> Result<(), (String, String)> {
        let mut tls_endpoints = false;
        for (key, list) in [("listen", &self.listen), ("connect", &self.connect)] {
            for (i, e) in list.iter().enumerate() {
                tls_endpoints |= check_endpoint(&format!("{key}[{i}]"), e)?;
            }
        }
        let tls_files = [&self.tls_root_ca, &self.tls_cert, &self.tls_key];
        let given = tls_files.iter().filter(|f| f.is_some()).count();
        if given != 0 && given != 3 {
            return Err((
                "tls_root_ca".into(),
                "tls_root_ca, tls_cert and tls_key go together: give all three or none".into(),
            ));
        }
        if tls_endpoints && given == 0 {
            return Err((
                "tls_root_ca".into(),
                "a tls/ endpoint needs tls_root_ca, tls_cert and tls_key".into(),
            ));
        }
        if self.credentials.is_some() != self.users.is_some() {
            return Err((
                "credentials".into(),
                "credentials (what this site presents) and users (whom it accepts) go together"
                    .into(),
            ));
        }
        Ok(())
    }
}

impl Section for GatewayConfig {
    const NAME: &'static str = "gateway";

    fn validate(&self, cfg: &DeploymentConfig) -> Result<(), (String, String)> {
        let bridges = !self.out.is_empty() || !self.inbound.is_empty();
        if bridges || !self.site.is_empty() {
            check_site("site", &self.site)?;
        }
        for (i, s) in self.from.iter().enumerate() {
            check_site(&format!("from[{i}]"), s)?;
            if *s == self.site {
                return Err((format!("from[{i}]"), format!("{s:?} is this site")));
            }
        }
        self.validate_topics(cfg)?;
        self.validate_link()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DRONES: &str = "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n\
                          [[drone]]\nid = 3\nstart = [5.0, 0.0, 20.0]\n";

    fn section(gw: &str) -> Result<GatewayConfig, ipc_types::config::ConfigError> {
        let text = format!("[gateway]\n{gw}\n{DRONES}");
        DeploymentConfig::parse(&text, "t.toml")?.section::<GatewayConfig>()
    }

    fn refused(gw: &str) -> (String, String) {
        let e = section(gw).expect_err(gw);
        (e.key, e.problem)
    }

    #[test]
    fn defaults_bridge_nothing_and_a_site_pair_passes() {
        let cfg = DeploymentConfig::parse(DRONES, "t.toml").unwrap();
        let g = cfg.section::<GatewayConfig>().unwrap();
        assert_eq!(g, GatewayConfig::default());
        assert!(g.own_drones(&cfg).is_empty());
        let g = section(
            "site = \"a\"\nlisten = [\"tcp/127.0.0.1:7447\"]\n\
             out = [\"drone/*/targets\", \"health/*\", \"drone/3/frame\"]",
        )
        .unwrap();
        let cfg = DeploymentConfig::parse(DRONES, "t.toml").unwrap();
        assert_eq!(g.own_drones(&cfg), vec![0, 3]);
        let g =
            section("site = \"b\"\nconnect = [\"tcp/10.0.0.1:7447\"]\nin = [\"global/tracks\"]")
                .unwrap();
        assert!(g.own_drones(&cfg).is_empty(), "nothing per drone goes out");
        let g = section("site = \"b\"\nout = [\"drone/*/select\"]").unwrap();
        assert!(
            g.own_drones(&cfg).is_empty(),
            "selections go to the drones' site"
        );
        let g = section("site = \"b\"\ndrones = [3, 3]").unwrap();
        assert_eq!(g.own_drones(&cfg), vec![3]);
    }

    #[test]
    fn bad_sections_are_named_by_key() {
        let k = |gw: &str| refused(gw).0;
        assert_eq!(
            k("out = [\"global/tracks\"]"),
            "gateway.site",
            "a bridge needs a site"
        );
        assert_eq!(k("site = \"Site A\""), "gateway.site");
        assert_eq!(
            k("site = \"a\"\nout = [\"drone/7/targets\"]"),
            "gateway.out[0]"
        );
        assert_eq!(k("site = \"a\"\nin = [\"drone/*/nope\"]"), "gateway.in[0]");
        assert_eq!(
            k("site = \"a\"\nout = [\"global/tracks\", \"global/tracks\"]"),
            "gateway.out[1]"
        );
        assert_eq!(
            k("site = \"a\"\nlisten = [\"udp/1.2.3.4:7447\"]"),
            "gateway.listen[0]"
        );
        assert_eq!(
            k("site = \"a\"\nconnect = [\"tcp/1.2.3.4\"]"),
            "gateway.connect[0]"
        );
        let (key, why) = refused("site = \"a\"\nlisten = [\"tls/0.0.0.0:7447\"]");
        assert_eq!(key, "gateway.tls_root_ca");
        assert!(why.contains("tls_cert"), "{why}");
        assert_eq!(
            k("site = \"a\"\ntls_cert = \"c.pem\""),
            "gateway.tls_root_ca"
        );
        assert_eq!(
            k("site = \"a\"\ncredentials = \"c\""),
            "gateway.credentials"
        );
        assert_eq!(k("site = \"a\"\nfrom = [\"a\"]"), "gateway.from[0]");
        assert_eq!(k("site = \"a\"\ndrones = [1]"), "gateway.drones[0]");
        assert_eq!(k("site = \"a\"\nout_queue = 0"), "gateway.out_queue");
        assert_eq!(
            k("site = \"a\"\nframe_quality = 0"),
            "gateway.frame_quality"
        );
        let e = section("site = \"a\"\nmode = \"bridge\"").unwrap_err();
        assert!(e.to_string().contains("bridge"), "{e}");
        let e = section("site = \"a\"\nlisten_on = []").unwrap_err();
        assert!(e.to_string().contains("listen_on"), "{e}");
        let (_, why) = refused("site = \"a\"\ntls_root_ca = \"ca.pem\"\ntls_key = \"k\"");
        assert!(why.contains("all three"), "{why}");
    }
}
