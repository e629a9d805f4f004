//! What crosses: the topic kinds and their wire codes, the `out` / `in` patterns of the
//! config, and the Zenoh key expressions (`skyweave/<site>/drone/<d>/targets`,
//! `skyweave/<site>/global/tracks`, `skyweave/<site>/health/<unit>`, and each gateway's
//! liveliness token `skyweave/<site>/gateway/drones/<d,d,..>`).

use ipc_types::TopicId;
use ipc_types::names::PREFIX;

/// A kind of topic that crosses, with its wire code (the header's topic kind).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kind {
    Detections = 1,
    Embeddings = 2,
    Tracks = 3,
    Targets = 4,
    Command = 5,
    Select = 6,
    Pose = 7,
    Global = 8,
    Health = 9,
    /// A downscaled JPEG of a frame.
    Frame = 10,
    /// The appearance of each per-drone track (`drone/{d}/track_embeddings`).
    TrackEmbeddings = 11,
}

/// Per kind: its name in topic names, and the short name of its `out_msgs_`, `out_bytes_`,
/// `in_msgs_` and `in_bytes_` counters (health's names have 24 characters at most).
macro_rules! kinds {
    ($($k:ident $name:literal $short:literal),* $(,)?) => {
        impl Kind {
            pub const ALL: [Kind; 11] = [$(Kind::$k),*];

            /// The kind's name: the last part of its topic name (`global` and `health` for those).
            pub fn name(self) -> &'static str {
                match self { $(Kind::$k => $name),* }
            }

            /// Health counter names of this kind: messages and bytes out, messages and bytes in.
            pub fn counters(self) -> [&'static str; 4] {
                match self {
                    $(Kind::$k => [
                        concat!("out_msgs_", $short),
                        concat!("out_bytes_", $short),
                        concat!("in_msgs_", $short),
                        concat!("in_bytes_", $short),
                    ]),*
                }
            }
        }
    };
}
kinds!(
    Detections "detections" "detections",
    Embeddings "embeddings" "embeddings",
    Tracks "tracks" "tracks",
    Targets "targets" "targets",
    Command "command" "command",
    Select "select" "select",
    Pose "pose" "pose",
    Global "global" "global",
    Health "health" "health",
    Frame "frame" "frame",
    TrackEmbeddings "track_embeddings" "trackemb",
);

impl Kind {
    pub fn from_wire(v: u8) -> Option<Kind> {
        Kind::ALL.into_iter().find(|k| *k as u8 == v)
    }

    /// Whether topics of this kind are per drone.
    pub fn per_drone(self) -> bool {
        !matches!(self, Kind::Global | Kind::Health)
    }

    /// The per-drone kind named `name` (`targets`, `frame`, ...).
    fn per_drone_named(name: &str) -> Option<Kind> {
        Kind::ALL
            .into_iter()
            .find(|k| k.per_drone() && k.name() == name)
    }

    /// The kind of a fabric topic (`None`: it does not cross, e.g. the simulator's truth).
    pub fn of(topic: TopicId) -> Option<Kind> {
        match topic {
            TopicId::GlobalTracks => Some(Kind::Global),
            t => {
                let name = t.to_string();
                let kind = name.rsplit('/').next()?;
                t.drone().and_then(|_| Kind::per_drone_named(kind))
            }
        }
    }

    /// The topic of this kind for drone `d` (`None` for global and health).
    pub fn topic(self, d: u32) -> Option<TopicId> {
        if !self.per_drone() {
            return None;
        }
        TopicId::parse(&format!("drone/{d}/{}", self.name()))
    }
}

/// One entry of `out` or `in`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Pattern {
    /// `drone/*/<kind>` (`None`: every drone) or `drone/<d>/<kind>`.
    Drone(Option<u32>, Kind),
    /// `global/tracks`.
    Global,
    /// `health/*` (`None`) or `health/<unit>`.
    Health(Option<String>),
}

impl Pattern {
    pub fn parse(s: &str) -> Result<Pattern, String> {
        let s = s.strip_prefix("skyweave/").unwrap_or(s);
        let kinds = || {
            let names = (Kind::ALL.iter())
                .filter(|k| k.per_drone())
                .map(|k| k.name());
            names.collect::<Vec<_>>().join(", ")
        };
        if s == "global/tracks" {
            return Ok(Pattern::Global);
        }
        if let Some(unit) = s.strip_prefix("health/") {
            return match unit {
                "*" => Ok(Pattern::Health(None)),
                u if is_unit(u) => Ok(Pattern::Health(Some(u.to_string()))),
                _ => Err(format!("{s:?}: a unit name is letters, digits, '-' or '_'")),
            };
        }
        let Some((d, kind)) = s.strip_prefix("drone/").and_then(|r| r.split_once('/')) else {
            return Err(format!(
                "{s:?}: a topic is drone/*/KIND, drone/N/KIND, global/tracks, health/* or \
                 health/UNIT"
            ));
        };
        let kind = Kind::per_drone_named(kind)
            .ok_or_else(|| format!("{s:?}: the kind is one of {}", kinds()))?;
        match d {
            "*" => Ok(Pattern::Drone(None, kind)),
            d => d
                .parse()
                .map(|d| Pattern::Drone(Some(d), kind))
                .map_err(|_| format!("{s:?}: the drone is * or a number")),
        }
    }

    /// The fabric topics this pattern names on a site with `drones` (none for health).
    pub fn topics(&self, drones: &[u32]) -> Vec<TopicId> {
        match self {
            Pattern::Drone(Some(d), k) => k.topic(*d).into_iter().collect(),
            Pattern::Drone(None, k) => drones.iter().filter_map(|&d| k.topic(d)).collect(),
            Pattern::Global => vec![TopicId::GlobalTracks],
            Pattern::Health(_) => Vec::new(),
        }
    }

    /// Whether the local unit `unit`'s health goes out under this pattern (a remote unit's
    /// health, `unit@site`, never does).
    pub fn takes_health(&self, unit: &str) -> bool {
        match self {
            Pattern::Health(_) if unit.contains('@') => false,
            Pattern::Health(None) => true,
            Pattern::Health(Some(u)) => u == unit,
            _ => false,
        }
    }

    /// The key expression that subscribes this pattern from every site.
    pub fn key_expr(&self) -> String {
        match self {
            Pattern::Drone(d, k) => {
                let d = d.map_or("*".to_string(), |d| d.to_string());
                format!("{PREFIX}/*/drone/{d}/{}", k.name())
            }
            Pattern::Global => format!("{PREFIX}/*/global/tracks"),
            Pattern::Health(u) => format!("{PREFIX}/*/health/{}", u.as_deref().unwrap_or("*")),
        }
    }
}

fn is_unit(u: &str) -> bool {
    !u.is_empty() && (u.bytes()).all(|c| c.is_ascii_alphanumeric() || c == b'-' || c == b'_')
}

/// The key of fabric topic `topic` of site `site`: `skyweave/<site>/drone/0/targets`.
pub fn key_of(site: &str, topic: TopicId) -> String {
    let name = topic.to_string();
    let rest = name.strip_prefix("skyweave/").unwrap_or(&name);
    format!("{PREFIX}/{site}/{rest}")
}

/// The key of unit `unit`'s health on site `site`.
pub fn health_key(site: &str, unit: &str) -> String {
    format!("{PREFIX}/{site}/health/{unit}")
}

/// What a key names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Remote {
    Topic(TopicId, Kind),
    /// A unit's health (its name on the remote site).
    Health(String),
}

/// The site and topic of a key (`None`: not a skyweave key of a kind that crosses).
pub fn parse_key(key: &str) -> Option<(&str, Remote)> {
    let rest = key.strip_prefix("skyweave/")?;
    let (site, topic) = rest.split_once('/')?;
    if let Some(unit) = topic.strip_prefix("health/") {
        return is_unit(unit).then(|| (site, Remote::Health(unit.to_string())));
    }
    let id = TopicId::parse(topic)?;
    Some((site, Remote::Topic(id, Kind::of(id)?)))
}

/// The local health name of a remote unit: `unit@site`.
pub fn remote_unit(unit: &str, site: &str) -> String {
    format!("{unit}@{site}")
}

/// Every gateway's liveliness token, from every site.
pub const TOKENS: &str = "skyweave/*/gateway/drones/*";

/// The liveliness token of site `site` that owns `drones`.
pub fn token_key(site: &str, drones: &[u32]) -> String {
    let list = if drones.is_empty() {
        "none".to_string()
    } else {
        let ids: Vec<String> = drones.iter().map(u32::to_string).collect();
        ids.join(",")
    };
    format!("{PREFIX}/{site}/gateway/drones/{list}")
}

/// The site and drones of a liveliness token.
pub fn parse_token(key: &str) -> Option<(&str, Vec<u32>)> {
    let rest = key.strip_prefix("skyweave/")?;
    let (site, list) = rest.split_once("/gateway/drones/")?;
    if site.contains('/') {
        return None;
    }
    if list == "none" {
        return Some((site, Vec::new()));
    }
    let drones = list.split(',').map(str::parse).collect::<Result<_, _>>();
    drones.ok().map(|d| (site, d))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_has_its_code_and_topic() {
        for k in Kind::ALL {
            assert_eq!(Kind::from_wire(k as u8), Some(k));
            if let Some(t) = k.topic(5) {
                assert_eq!(Kind::of(t), Some(k), "{t}");
            }
            assert!(k.counters().iter().all(|c| c.len() <= 24), "{k:?}");
        }
        assert_eq!(Kind::from_wire(0), None);
        assert_eq!(Kind::from_wire(12), None);
        assert_eq!(
            Kind::of(TopicId::TrackEmbeddings(1)),
            Some(Kind::TrackEmbeddings)
        );
        assert_eq!(Kind::of(TopicId::GlobalTracks), Some(Kind::Global));
        assert_eq!(Kind::of(TopicId::SimTruth), None);
        assert_eq!(Kind::of(TopicId::Frame(2)), Some(Kind::Frame));
    }

    #[test]
    fn patterns_parse_expand_and_subscribe() {
        let p = Pattern::parse("drone/*/targets").unwrap();
        assert_eq!(p, Pattern::Drone(None, Kind::Targets));
        assert_eq!(
            p.topics(&[0, 2]),
            vec![TopicId::Targets(0), TopicId::Targets(2)]
        );
        assert_eq!(p.key_expr(), "skyweave/*/drone/*/targets");
        let p = Pattern::parse("skyweave/drone/3/frame").unwrap();
        assert_eq!(p.topics(&[0]), vec![TopicId::Frame(3)]);
        assert_eq!(Pattern::parse("global/tracks"), Ok(Pattern::Global));
        let h = Pattern::parse("health/*").unwrap();
        assert!(h.takes_health("tracker-0"));
        assert!(
            !h.takes_health("tracker-0@a"),
            "a remote unit's health never goes out"
        );
        let h = Pattern::parse("health/ingest").unwrap();
        assert!(h.takes_health("ingest") && !h.takes_health("detector"));
        assert_eq!(h.key_expr(), "skyweave/*/health/ingest");
        for bad in [
            "drone/x/targets",
            "drone/*/truth",
            "sim/truth",
            "health/a b",
            "drone/1",
        ] {
            assert!(Pattern::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn keys_round_trip_with_site_and_drone() {
        let k = key_of("a", TopicId::Targets(3));
        assert_eq!(k, "skyweave/a/drone/3/targets");
        assert_eq!(
            parse_key(&k),
            Some(("a", Remote::Topic(TopicId::Targets(3), Kind::Targets)))
        );
        assert_eq!(
            key_of("b", TopicId::GlobalTracks),
            "skyweave/b/global/tracks"
        );
        let h = health_key("a", "localizer-1");
        assert_eq!(
            parse_key(&h),
            Some(("a", Remote::Health("localizer-1".into())))
        );
        assert_eq!(parse_key("skyweave/a/sim/truth"), None);
        assert_eq!(parse_key("other/a/drone/0/targets"), None);
        assert_eq!(remote_unit("ingest", "a"), "ingest@a");
    }

    #[test]
    fn tokens_carry_the_site_and_its_drones() {
        let t = token_key("a", &[0, 1, 15]);
        assert_eq!(t, "skyweave/a/gateway/drones/0,1,15");
        assert_eq!(parse_token(&t), Some(("a", vec![0, 1, 15])));
        assert_eq!(parse_token(&token_key("b", &[])), Some(("b", vec![])));
        assert_eq!(parse_token("skyweave/a/gateway/drones/x"), None);
    }
}
