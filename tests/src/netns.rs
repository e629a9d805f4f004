//! Two hosts on one machine, for the tests that cross hosts (tests/tests/gateway_netns.rs):
//! each host is a network namespace of its own (`ip netns add`, a name unique to the run),
//! the two joined by a veth pair whose ends have addresses that exist only inside those
//! namespaces (10.231.0.1/30 on A, 10.231.0.2/30 on B). Each host also gets its own fabric
//! (its own `SKYWEAVE_NAMESPACE`, [`Namespace`]), so its iceoryx2 services are its alone.
//!
//! Processes start inside a host with `ip netns exec NETNS PROGRAM ...` (which execs the
//! program itself: the pid is the program's). Dropping [`TwoHosts`] ends whatever still runs
//! in its namespaces (by pid, `ip netns pids`) and deletes them, the veth pair with them,
//! even when the test failed; namespaces left by a run that was killed outright (its
//! process gone) are removed by the next one.
//!
//! Making network namespaces needs CAP_NET_ADMIN (root): without it [`TwoHosts::new`]
//! panics with a message that says so. A test of the hosts fails there, it does not skip.

use std::path::PathBuf;
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use crate::proc::{Namespace, repo};

/// The prefix of every network namespace these tests make: `swgw{pid}x{n}{a|b}`.
const PREFIX: &str = "swgw";

/// One host: its network namespace, its end of the veth pair, its address there, and its
/// fabric.
pub struct Host {
    /// `ip netns` name.
    pub netns: String,
    /// Its veth end (inside `netns`).
    pub veth: String,
    /// Its address on the veth, without the prefix length.
    pub addr: String,
    /// Its own iceoryx2 fabric.
    pub fabric: Namespace,
}

impl Host {
    /// `program` run inside this host (`ip netns exec`) in its fabric, from the repository
    /// root; not started yet.
    pub fn command(&self, program: PathBuf) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.netns])
            .arg(program)
            .env(ipc_types::ports::NAMESPACE_ENV, &self.fabric.0)
            .current_dir(repo());
        c
    }

    /// Another host in this one's network namespace (the same addresses) with a fabric of
    /// its own: a second site on the same machine of the network.
    pub fn beside(&self) -> Host {
        Host {
            netns: self.netns.clone(),
            veth: self.veth.clone(),
            addr: self.addr.clone(),
            fabric: Namespace::new(),
        }
    }

    /// `ip ARGS...` inside this host; panics with its stderr when it fails.
    pub fn ip(&self, args: &[&str]) -> String {
        let mut full = vec!["-n", self.netns.as_str()];
        full.extend_from_slice(args);
        ip(&full).unwrap_or_else(|e| panic!("{}: {e}", self.netns))
    }

    /// Takes its veth end down (`up == false`) or up: the link between the hosts is cut or
    /// restored.
    pub fn set_link(&self, up: bool) {
        self.ip(&["link", "set", &self.veth, if up { "up" } else { "down" }]);
    }

    /// Bytes sent and received on its veth end so far (`/sys/class/net` as seen from
    /// inside the namespace, through `ip -s link`).
    pub fn veth_bytes(&self) -> (u64, u64) {
        let out = self.ip(&["-s", "-o", "link", "show", "dev", &self.veth]);
        veth_counters(&out).unwrap_or_else(|| panic!("cannot read the counters of {out:?}"))
    }
}

/// `(tx_bytes, rx_bytes)` from one line of `ip -s -o link show`.
fn veth_counters(line: &str) -> Option<(u64, u64)> {
    // "... RX:  bytes packets ... \    1234    5 ... \    TX:  bytes ... \    987 ..."
    let parts: Vec<&str> = line.split('\\').map(str::trim).collect();
    let after = |tag: &str| -> Option<u64> {
        let i = parts.iter().position(|p| p.starts_with(tag))?;
        parts.get(i + 1)?.split_whitespace().next()?.parse().ok()
    };
    Some((after("TX:")?, after("RX:")?))
}

/// Runs `ip ARGS`, its stdout on success, `Err` with the command and its stderr otherwise.
fn ip(args: &[&str]) -> Result<String, String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("cannot run `ip {}`: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(format!(
            "`ip {}` failed ({}): {}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Two hosts joined by a veth pair; everything removed when dropped.
pub struct TwoHosts {
    pub a: Host,
    pub b: Host,
}

impl TwoHosts {
    /// Makes the namespaces, the veth pair and the addresses, with `lo` up in both; panics
    /// with a clear message when network namespaces cannot be made here.
    pub fn new() -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        remove_stale();
        let n = N.fetch_add(1, Ordering::SeqCst);
        let base = format!("{PREFIX}{}x{n}", std::process::id());
        // A veth's name has at most 15 characters ("vgw" + 8 hex digits + the side).
        let tag = format!("{:x}", std::process::id() ^ (n << 24));
        let host = |side: char, addr: &str| Host {
            netns: format!("{base}{side}"),
            veth: format!("vgw{tag}{side}"),
            addr: addr.to_string(),
            fabric: Namespace::new(),
        };
        let hosts = TwoHosts {
            a: host('a', "10.231.0.1"),
            b: host('b', "10.231.0.2"),
        };
        if let Err(e) = ip(&["netns", "add", &hosts.a.netns]) {
            panic!(
                "cannot make a network namespace for the two-host test ({e}). It needs \
                 CAP_NET_ADMIN and CAP_SYS_ADMIN (run the tests as root, or in a container \
                 with those capabilities); it fails rather than skips, so that the gateway's \
                 crossing is never reported as tested when it was not"
            );
        }
        let setup = || -> Result<(), String> {
            ip(&["netns", "add", &hosts.b.netns])?;
            ip(&[
                "link",
                "add",
                &hosts.a.veth,
                "netns",
                &hosts.a.netns,
                "type",
                "veth",
                "peer",
                "name",
                &hosts.b.veth,
                "netns",
                &hosts.b.netns,
            ])?;
            for h in [&hosts.a, &hosts.b] {
                let cidr = format!("{}/30", h.addr);
                ip(&["-n", &h.netns, "addr", "add", &cidr, "dev", &h.veth])?;
                ip(&["-n", &h.netns, "link", "set", &h.veth, "up"])?;
                ip(&["-n", &h.netns, "link", "set", "lo", "up"])?;
            }
            Ok(())
        };
        if let Err(e) = setup() {
            panic!("cannot set up the two hosts: {e}");
        }
        hosts
    }

    /// Waits (bounded) until both veth ends have their carrier (`LOWER_UP`); panics after
    /// `timeout`.
    pub fn wait_linked(&self, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        loop {
            let a = self.a.ip(&["-o", "link", "show", "dev", &self.a.veth]);
            let b = self.b.ip(&["-o", "link", "show", "dev", &self.b.veth]);
            if a.contains("LOWER_UP") && b.contains("LOWER_UP") {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "the veth pair is not up within {timeout:?}: {a} / {b}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Default for TwoHosts {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for TwoHosts {
    fn drop(&mut self) {
        for h in [&self.a, &self.b] {
            remove_netns(&h.netns);
        }
    }
}

/// Ends the processes still inside `netns` (by pid: only this run's own processes live
/// there) and deletes it; its veth end goes with it.
fn remove_netns(netns: &str) {
    for _ in 0..3 {
        let pids: Vec<i32> = ip(&["netns", "pids", netns])
            .map(|o| {
                o.split_whitespace()
                    .filter_map(|p| p.parse().ok())
                    .collect()
            })
            .unwrap_or_default();
        if pids.is_empty() {
            break;
        }
        for p in pids {
            // SAFETY: kill(2) on a process inside this run's own network namespace.
            unsafe { libc::kill(p, libc::SIGKILL) };
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = ip(&["netns", "del", netns]);
}

/// Removes the namespaces of earlier runs whose process is gone (a run killed outright
/// never drops its [`TwoHosts`]).
fn remove_stale() {
    let Ok(list) = ip(&["netns", "list"]) else {
        return;
    };
    for name in list.lines().filter_map(|l| l.split_whitespace().next()) {
        let Some(rest) = name.strip_prefix(PREFIX) else {
            continue;
        };
        let pid: Option<u32> = rest.split('x').next().and_then(|p| p.parse().ok());
        if pid.is_some_and(|p| {
            p != std::process::id() && !PathBuf::from(format!("/proc/{p}")).exists()
        }) {
            remove_netns(name);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::veth_counters;

    #[test]
    fn veth_counters_are_read_from_ip_s_o_link() {
        let line = "2: vgwa@if2: <BROADCAST,MULTICAST,UP,LOWER_UP> mtu 1500 qdisc noqueue state UP \
                    mode DEFAULT group default qlen 1000\\    link/ether 16:f4:3d:22:98:70 brd \
                    ff:ff:ff:ff:ff:ff link-netns b\\    RX:  bytes packets errors dropped  missed   \
                    mcast           \\             1234       7      0       0       0       0 \
                    \\    TX:  bytes packets errors dropped carrier collsns           \\            \
                    90       1      0       0       0       0 ";
        assert_eq!(veth_counters(line), Some((90, 1234)));
        assert_eq!(veth_counters("garbage"), None);
    }
}
