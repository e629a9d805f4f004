//! Whether `/dev/shm` can hold the fabric, checked when a service starts.
//!
//! iceoryx2 sizes its segments with `ftruncate`, which a tmpfs grants beyond its size; the
//! pages are only claimed when first written, and a write the tmpfs cannot hold kills the
//! writer with SIGBUS, minutes into a flight. So every service compares the size of
//! `/dev/shm` with what the deployment's services can take ([`FabricConfig::shm_estimate`],
//! the figure `fabric.shm_budget_mib` is checked against) before it opens a port, and
//! refuses to start (exit 2) with the sizes and the fix when it cannot fit.
//!
//! The filesystem's whole size is compared, not its free space: the running services of
//! the same fabric already hold part of it, and a restarted one must not be refused for
//! that. Free space below the need is only warned about.
//!
//! [`FabricConfig::shm_estimate`]: crate::config::FabricConfig::shm_estimate

use std::ffi::CString;
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};

use crate::DeploymentConfig;

/// Where iceoryx2 keeps its shared memory on Linux.
pub const SHM_DIR: &str = "/dev/shm";

const MIB: f64 = (1u64 << 20) as f64;

/// Why the fabric cannot start in this `/dev/shm`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShmError {
    #[error("cannot read the size of {dir}: {detail}")]
    Stat { dir: PathBuf, detail: String },
    #[error(
        "{dir} holds {:.1} MiB, but the services of this deployment ({drones} drones) can take \
         up to {:.1} MiB of shared memory: give {dir} more room (e.g. `mount -o remount,size=128M \
         {dir}`, or `--shm-size` of a container), or lower fabric.frame_subscribers, \
         fabric.frame_buffer or fabric.message_buffer",
        *size as f64 / MIB,
        *need as f64 / MIB
    )]
    TooSmall {
        dir: PathBuf,
        size: u64,
        need: u64,
        drones: usize,
    },
}

/// Size and free space of a filesystem, bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Space {
    pub size: u64,
    pub available: u64,
}

/// The size and free space of the filesystem holding `dir` (statvfs).
pub fn space(dir: &Path) -> Result<Space, ShmError> {
    let stat_err = |detail: String| ShmError::Stat {
        dir: dir.to_path_buf(),
        detail,
    };
    let c = CString::new(dir.as_os_str().as_bytes()).map_err(|e| stat_err(e.to_string()))?;
    // SAFETY: `statvfs` writes only into `st`, which lives for the call; `c` is a valid
    // NUL-terminated path.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(c.as_ptr(), &mut st) } != 0 {
        return Err(stat_err(std::io::Error::last_os_error().to_string()));
    }
    let frsize = st.f_frsize as u64;
    Ok(Space {
        size: (st.f_blocks as u64).saturating_mul(frsize),
        available: (st.f_bavail as u64).saturating_mul(frsize),
    })
}

/// The most shared memory the services of `cfg` can take, bytes.
pub fn need(cfg: &DeploymentConfig) -> u64 {
    let frames: Vec<usize> = cfg
        .drones
        .iter()
        .map(|d| cfg.camera_of(d).frame_bytes())
        .collect();
    cfg.fabric.shm_estimate(&frames)
}

/// Refuses a `dir` (normally [`SHM_DIR`]) smaller than what the services of `cfg` can
/// take; warns when its free space is.
pub fn check_dir(cfg: &DeploymentConfig, dir: &Path) -> Result<Space, ShmError> {
    let s = space(dir)?;
    let need = need(cfg);
    if s.size < need {
        return Err(ShmError::TooSmall {
            dir: dir.to_path_buf(),
            size: s.size,
            need,
            drones: cfg.drones.len(),
        });
    }
    if s.available < need {
        tracing::warn!(
            "{} has {:.1} MiB free of {:.1} MiB; this deployment's services can take up to \
             {:.1} MiB (other users of {0} may leave too little)",
            dir.display(),
            s.available as f64 / MIB,
            s.size as f64 / MIB,
            need as f64 / MIB
        );
    }
    Ok(s)
}

/// [`check_dir`] on [`SHM_DIR`].
pub fn check(cfg: &DeploymentConfig) -> Result<Space, ShmError> {
    check_dir(cfg, Path::new(SHM_DIR))
}

#[cfg(test)]
mod tests {
    use super::*;

    const FOUR: &str = "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n\
        [[drone]]\nid = 1\nstart = [1.0, 0.0, 20.0]\n\
        [[drone]]\nid = 2\nstart = [2.0, 0.0, 20.0]\n\
        [[drone]]\nid = 3\nstart = [3.0, 0.0, 20.0]\n";

    #[test]
    fn a_missing_directory_is_an_error_naming_it() {
        let cfg = DeploymentConfig::parse(FOUR, "t.toml").unwrap_or_else(|e| panic!("{e}"));
        let e = check_dir(&cfg, Path::new("/no/such/dir")).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("cannot read the size of /no/such/dir"),
            "{e}"
        );
    }

    #[test]
    fn the_need_grows_with_the_drones_and_the_error_names_sizes_and_fix() {
        let cfg = DeploymentConfig::parse(FOUR, "t.toml").unwrap_or_else(|e| panic!("{e}"));
        let one =
            DeploymentConfig::parse(&FOUR[..FOUR.find("[[drone]]\nid = 1").unwrap_or(0)], "t")
                .unwrap_or_else(|e| panic!("{e}"));
        assert!(need(&one) < need(&cfg));
        let e = ShmError::TooSmall {
            dir: SHM_DIR.into(),
            size: 2 << 20,
            need: need(&cfg),
            drones: 4,
        };
        let text = e.to_string();
        assert!(
            text.starts_with("/dev/shm holds 2.0 MiB") && text.contains("fabric.frame_buffer"),
            "{text}"
        );
    }
}
