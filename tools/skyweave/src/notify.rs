//! The service manager's side of `sd_notify(3)`, for `skyweave up`: one datagram socket per
//! child, named to it in `NOTIFY_SOCKET`, from which the supervisor learns readiness
//! (`READY=1`), liveness (`WATCHDOG=1`), a status line and the stop. The services speak it
//! through `runtime::notify` exactly as they speak it to systemd, so one mechanism serves
//! development and deployment.

use std::io::ErrorKind;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};

/// One state change a service sent.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Notice {
    Ready,
    Watchdog,
    Stopping,
    Status(String),
}

/// Parses one datagram: newline-separated `KEY=VALUE` assignments; unknown keys and
/// `READY=0`-like values are ignored, as systemd does.
pub fn parse(datagram: &[u8]) -> Vec<Notice> {
    String::from_utf8_lossy(datagram)
        .lines()
        .filter_map(|l| match l.split_once('=') {
            Some(("READY", "1")) => Some(Notice::Ready),
            Some(("WATCHDOG", "1")) => Some(Notice::Watchdog),
            Some(("STOPPING", "1")) => Some(Notice::Stopping),
            Some(("STATUS", s)) => Some(Notice::Status(s.to_string())),
            _ => None,
        })
        .collect()
}

/// A bound, non-blocking notify socket.
pub struct NotifySocket {
    path: PathBuf,
    sock: UnixDatagram,
}

impl NotifySocket {
    /// Binds `dir/name.notify`, replacing a stale socket file of an earlier run.
    pub fn bind(dir: &Path, name: &str) -> std::io::Result<Self> {
        let path = dir.join(format!("{name}.notify"));
        match std::fs::remove_file(&path) {
            Err(e) if e.kind() != ErrorKind::NotFound => return Err(e),
            _ => {}
        }
        let sock = UnixDatagram::bind(&path)?;
        sock.set_nonblocking(true)?;
        Ok(Self { path, sock })
    }

    /// What goes in the child's `NOTIFY_SOCKET`.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Everything received since the last call.
    pub fn drain(&self) -> Vec<Notice> {
        let mut out = Vec::new();
        let mut buf = [0u8; 4096];
        // Bounded: a child cannot keep the supervisor here.
        for _ in 0..256 {
            match self.sock.recv(&mut buf) {
                Ok(n) => out.extend(parse(&buf[..n])),
                Err(_) => break,
            }
        }
        out
    }
}

impl Drop for NotifySocket {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn datagrams_parse_as_systemd_reads_them() {
        assert_eq!(
            parse(b"READY=1\nSTATUS=frames_in=3 x=1\n"),
            vec![Notice::Ready, Notice::Status("frames_in=3 x=1".into())]
        );
        assert_eq!(parse(b"WATCHDOG=1"), vec![Notice::Watchdog]);
        assert_eq!(
            parse(b"STOPPING=1\nREADY=0\nFOO=1\nnonsense"),
            vec![Notice::Stopping]
        );
    }

    #[test]
    fn what_a_client_sends_arrives() {
        let dir = tempfile::tempdir().expect("tempdir");
        let s = NotifySocket::bind(dir.path(), "unit-a").expect("bind");
        let c = UnixDatagram::unbound().expect("socket");
        c.send_to(b"READY=1\nSTATUS=ok", s.path()).expect("send");
        c.send_to(b"WATCHDOG=1", s.path()).expect("send");
        assert_eq!(
            s.drain(),
            vec![Notice::Ready, Notice::Status("ok".into()), Notice::Watchdog]
        );
        assert!(s.drain().is_empty());
        let p = s.path().to_path_buf();
        drop(s);
        assert!(!p.exists(), "the socket file is removed with it");
        // A stale file from an earlier run is replaced.
        std::fs::write(&p, b"").expect("write");
        assert!(NotifySocket::bind(dir.path(), "unit-a").is_ok());
    }
}
