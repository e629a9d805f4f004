//! The other sites and their drones, and what this gateway takes from them.
//!
//! Every gateway announces its site and the drones it owns in a Zenoh liveliness token
//! ([`crate::topics::token_key`]); every gateway sees the others'. A drone id that two sites
//! own is a clash: at start it is refused (the gateway does not start), later (a site that
//! was out of reach at start) the clashing site's messages for those drones are refused and
//! counted. Per-drone messages keep their drone ids across sites.

use std::collections::BTreeMap;

/// Two sites own the same drone ids.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "drone id(s) {ids:?} are used by site {other:?} and by {by}: give every drone one id across \
     the sites ([[drone]] id, [gateway] drones)"
)]
pub struct Clash {
    pub other: String,
    /// "this site (a)" or "site \"c\"".
    pub by: String,
    pub ids: Vec<u32>,
}

/// Why a message from another site is not taken; each is a health counter of that name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Skip {
    /// This site's own message coming back.
    Own,
    /// A site not in `from`.
    SiteRefused,
    /// A drone that the local config has no `[[drone]]` for.
    DroneUnknown,
    /// A drone this site owns, or one the sending site shares with another.
    DroneClash,
}

impl Skip {
    pub fn kind(self) -> &'static str {
        match self {
            Skip::Own => "own_echo",
            Skip::SiteRefused => "site_refused",
            Skip::DroneUnknown => "drone_unknown",
            Skip::DroneClash => "drone_clash",
        }
    }
}

/// This site, the others seen so far, and the drones each owns.
#[derive(Debug, Clone)]
pub struct Sites {
    site: String,
    own: Vec<u32>,
    /// Drones of the local config (the only ones republished).
    local: Vec<u32>,
    /// Sites `in` takes from (empty: all).
    from: Vec<String>,
    others: BTreeMap<String, Vec<u32>>,
    /// Per other site, the drone ids it shares with an earlier one (its messages for them
    /// are refused).
    clashing: BTreeMap<String, Vec<u32>>,
}

impl Sites {
    pub fn new(site: &str, own: Vec<u32>, local: Vec<u32>, from: Vec<String>) -> Self {
        Self {
            site: site.to_string(),
            own,
            local,
            from,
            others: BTreeMap::new(),
            clashing: BTreeMap::new(),
        }
    }

    pub fn site(&self) -> &str {
        &self.site
    }

    pub fn own(&self) -> &[u32] {
        &self.own
    }

    /// Other sites alive.
    pub fn count(&self) -> usize {
        self.others.len()
    }

    /// Site `other` announced `drones`. A clash with this site or an earlier one is
    /// returned (and remembered: that site's messages for those drones are refused).
    pub fn joined(&mut self, other: &str, drones: &[u32]) -> Result<(), Clash> {
        if other == self.site {
            return Ok(());
        }
        self.others.insert(other.to_string(), drones.to_vec());
        let mine: Vec<u32> = (drones.iter().copied())
            .filter(|d| self.own.contains(d))
            .collect();
        if !mine.is_empty() {
            self.clashing.insert(other.to_string(), mine.clone());
            return Err(Clash {
                other: other.to_string(),
                by: format!("this site ({})", self.site),
                ids: mine,
            });
        }
        for (s, theirs) in &self.others {
            if s == other || self.clashing.contains_key(s) {
                continue;
            }
            let shared: Vec<u32> = (drones.iter().copied())
                .filter(|d| theirs.contains(d))
                .collect();
            if !shared.is_empty() {
                let c = Clash {
                    other: other.to_string(),
                    by: format!("site {s:?}"),
                    ids: shared.clone(),
                };
                self.clashing.insert(other.to_string(), shared);
                return Err(c);
            }
        }
        Ok(())
    }

    /// Site `other`'s gateway is gone.
    pub fn left(&mut self, other: &str) {
        self.others.remove(other);
        self.clashing.remove(other);
    }

    /// Whether a message from `site` (about `drone`, for a per-drone topic) is taken. A
    /// request to a drone (`to_drone`: the operator's selection) may be about one of this
    /// site's own drones; anything else about one is a clash.
    pub fn accept(&self, site: &str, drone: Option<u32>, to_drone: bool) -> Result<(), Skip> {
        if site == self.site {
            return Err(Skip::Own);
        }
        if !self.from.is_empty() && !self.from.iter().any(|s| s == site) {
            return Err(Skip::SiteRefused);
        }
        let Some(d) = drone else { return Ok(()) };
        if !self.local.contains(&d) {
            return Err(Skip::DroneUnknown);
        }
        let clashes = self.clashing.get(site).is_some_and(|ids| ids.contains(&d));
        if (self.own.contains(&d) && !to_drone) || clashes {
            return Err(Skip::DroneClash);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn site_b() -> Sites {
        Sites::new("b", vec![], vec![0, 1, 2, 3], vec![])
    }

    #[test]
    fn a_site_owning_one_of_our_drones_is_refused_by_name() {
        let mut a = Sites::new("a", vec![0, 1, 2, 3], vec![0, 1, 2, 3], vec![]);
        assert_eq!(a.joined("b", &[]), Ok(()));
        let e = a.joined("c", &[3, 4]).unwrap_err();
        assert_eq!(e.ids, vec![3]);
        let text = e.to_string();
        assert!(
            text.contains("site \"c\"") && text.contains("this site (a)"),
            "{text}"
        );
        assert_eq!(a.accept("c", Some(3), false), Err(Skip::DroneClash));
        assert_eq!(a.count(), 2);
        a.left("c");
        assert_eq!(a.count(), 1);
    }

    #[test]
    fn two_other_sites_with_one_drone_id_refuse_the_later_ones_messages() {
        let mut b = site_b();
        assert_eq!(b.joined("a", &[0, 1]), Ok(()));
        assert_eq!(b.accept("a", Some(1), false), Ok(()));
        let e = b.joined("c", &[1, 2]).unwrap_err();
        assert_eq!((e.by.as_str(), e.ids.as_slice()), ("site \"a\"", &[1][..]));
        assert_eq!(b.accept("c", Some(1), false), Err(Skip::DroneClash));
        assert_eq!(
            b.accept("c", Some(2), false),
            Ok(()),
            "its other drones are taken"
        );
        assert_eq!(
            b.accept("a", Some(1), false),
            Ok(()),
            "the first owner keeps its drone"
        );
    }

    #[test]
    fn messages_are_taken_by_site_and_drone() {
        let b = Sites::new("b", vec![], vec![0, 1], vec!["a".into()]);
        assert_eq!(b.accept("a", Some(0), false), Ok(()));
        assert_eq!(b.accept("a", None, false), Ok(()));
        assert_eq!(b.accept("b", Some(0), false), Err(Skip::Own));
        assert_eq!(b.accept("c", Some(0), false), Err(Skip::SiteRefused));
        assert_eq!(b.accept("a", Some(9), false), Err(Skip::DroneUnknown));
        let a = Sites::new("a", vec![0], vec![0], vec![]);
        assert_eq!(
            a.accept("b", Some(0), false),
            Err(Skip::DroneClash),
            "our own drone"
        );
        assert_eq!(
            a.accept("b", Some(0), true),
            Ok(()),
            "a selection for our own drone"
        );
    }
}
