//! `cargo xtask setup`: installs what is missing; silent and quick when nothing is.
//! `cargo xtask demo` installs only its part ([`setup_demo`]).
//!
//! - ONNX Runtime, unpacked from the `onnxruntime` PyPI wheel (`pip download` only: no
//!   Python environment is changed) into `target/onnxruntime/lib/`.
//! - Debian packages in [`DEBIAN_PACKAGES`], with `apt-get install -y` when `dpkg -s`
//!   says one is missing.
//! - The MAVLink bridge test's Python environment, `target/venv-mavlink` with
//!   `tests/mavlink/requirements.txt` (pymavlink), remade when the requirements change.
//! - The ultralytics peer's Python environment, `target/venv-ultralytics`, made by
//!   `tools/peer-ultralytics/setup.sh` (about 5 GB: torch and its CUDA libraries), remade
//!   when its requirements change. It is kept in the user's cache (`$SKYWEAVE_CACHE_DIR`, else
//!   `$XDG_CACHE_HOME/skyweave`, else `~/.cache/skyweave`) and `target/venv-ultralytics` is a
//!   link to it, so a fresh clone of the same machine (CI's) reuses it instead of unpacking
//!   5 GB again (10 minutes from pip's cache).
//! - mdBook, built from crates.io into the same cache (`cargo xtask docs`).

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use anyhow::{Context, Result, bail};

use crate::target_dir;

/// Debian packages the build, the tests or the demo need beyond a Rust toolchain and
/// python3 (with pip).
///
/// `systemd` and `iproute2`: deploy/systemd-test.sh boots systemd in private namespaces and
/// brings up their loopback. `chromium`: the operator console's browser test
/// (tests/tests/console.rs, driven by playwright-core from [`browser_tests`]). `tmux`: the
/// terminal `skyweave top` is tested in (tests/tests/top.rs). GStreamer (the `-dev` packages
/// to build against, the plugins, libav's decoder, the RTSP server and `gst-launch-1.0`):
/// ingest's `video` source and its tests (tests/tests/video_ingest.rs).
/// `openssl`: `deploy/gateway-certs.sh`, which the gateway's tests make their certificates with;
/// `iproute2` also makes the two hosts of tests/tests/gateway_netns.rs.
pub const DEBIAN_PACKAGES: &[&str] = &[
    "python3-venv",
    "systemd",
    "iproute2",
    "openssl",
    "chromium",
    "tmux",
    "libgstreamer1.0-dev",
    "libgstreamer-plugins-base1.0-dev",
    "gstreamer1.0-plugins-base",
    "gstreamer1.0-plugins-good",
    "gstreamer1.0-plugins-bad",
    "gstreamer1.0-plugins-ugly",
    "gstreamer1.0-libav",
    "libgstrtspserver-1.0-dev",
    "gstreamer1.0-rtsp",
    "gstreamer1.0-tools",
];

/// ONNX Runtime version, matching ort's `api-31` feature in the workspace.
pub const ORT_VERSION: &str = "1.31.1";

/// One wheel per CPU architecture; the library inside is the same for every Python
/// version, so the Python tags are fixed and the download does not depend on the local
/// python3.
struct Wheel {
    arch: &'static str,
    /// Tried in order by pip.
    platforms: &'static [&'static str],
    /// Size and SHA-256 of `onnxruntime/capi/libonnxruntime.so.<ORT_VERSION>` inside.
    size: u64,
    sha256: &'static str,
}

const WHEELS: &[Wheel] = &[
    Wheel {
        arch: "x86_64",
        platforms: &[
            "manylinux_2_28_x86_64",
            "manylinux_2_27_x86_64",
            "manylinux_2_17_x86_64",
        ],
        size: 29_352_200,
        sha256: "fc44112fbe06d7d689c57e11d3862031f64711007e4ee020f8eed5185fd2c1d3",
    },
    Wheel {
        arch: "aarch64",
        platforms: &["manylinux_2_28_aarch64", "manylinux_2_17_aarch64"],
        size: 25_265_040,
        sha256: "8aa3b76b28c778a2b1dd660d34161adb1d508c9ccd04ff9dc80e26eca5df8467",
    },
];
const WHEEL_PYTHON: &str = "3.12";
const WHEEL_ABI: &str = "cp312";

fn ort_dir() -> PathBuf {
    target_dir().join("onnxruntime")
}

fn lib_name() -> String {
    format!("libonnxruntime.so.{ORT_VERSION}")
}

/// The versioned library setup installs.
pub fn bundled_ort_lib() -> PathBuf {
    ort_dir().join("lib").join(lib_name())
}

/// `libonnxruntime.so`, the symlink to [`bundled_ort_lib`] that `ORT_DYLIB_PATH` names.
pub fn bundled_ort_link() -> PathBuf {
    ort_dir().join("lib").join("libonnxruntime.so")
}

/// Debian packages the demo needs: GStreamer to build ingest against (its `video` source is
/// in every ingest binary). The rest of [`DEBIAN_PACKAGES`] is for the tests.
pub const DEMO_DEBIAN_PACKAGES: &[&str] =
    &["libgstreamer1.0-dev", "libgstreamer-plugins-base1.0-dev"];

/// What `cargo xtask demo` runs and nothing more: the GStreamer headers ingest builds
/// against and the bundled ONNX Runtime. No browser, no virtualenvs, no mdBook.
pub fn setup_demo() -> Result<()> {
    debian_packages(DEMO_DEBIAN_PACKAGES)?;
    bundled_onnxruntime()
}

/// Everything the build, the tests, the benches and the book need.
pub fn setup() -> Result<()> {
    debian_packages(DEBIAN_PACKAGES)?;
    bundled_onnxruntime()?;
    mavlink_venv()?;
    ultralytics_venv()?;
    browser_tests()?;
    crate::docs::install_mdbook()
}

fn bundled_onnxruntime() -> Result<()> {
    if let Err(e) = onnxruntime() {
        // A user who brings their own ONNX Runtime is not blocked by the bundled one.
        match std::env::var_os("ORT_DYLIB_PATH").filter(|v| !v.is_empty()) {
            Some(p) if Path::new(&p).is_file() => eprintln!(
                "xtask setup: warning: bundled ONNX Runtime not installed ({e:#}); \
                 using ORT_DYLIB_PATH={}",
                Path::new(&p).display()
            ),
            _ => return Err(e),
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// The operator console's browser test

/// Where `npm ci` installs playwright-core for tests/tests/console.rs (`node_modules/`).
pub fn browser_dir() -> PathBuf {
    target_dir().join("browser")
}

/// Installs the pinned `tests/browser/package-lock.json` (playwright-core; the browser is
/// Debian's chromium, never a download) into [`browser_dir`], unless the copy of the lock
/// it was installed from (written last) is the same.
fn browser_tests() -> Result<()> {
    let dir = browser_dir();
    let src = crate::root().join("tests/browser");
    let lock = fs::read(src.join("package-lock.json"))
        .with_context(|| format!("cannot read {}/package-lock.json", src.display()))?;
    let stamp = dir.join("package-lock.installed.json");
    let pkg = dir.join("node_modules/playwright-core/package.json");
    if pkg.is_file() && fs::read(&stamp).is_ok_and(|have| have == lock) {
        return Ok(());
    }
    eprintln!(
        "xtask setup: installing playwright-core (tests/browser/package-lock.json) into {}",
        dir.display()
    );
    fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for f in ["package.json", "package-lock.json"] {
        fs::copy(src.join(f), dir.join(f))
            .with_context(|| format!("cannot copy tests/browser/{f}"))?;
    }
    let out = Command::new("npm")
        .args(["ci", "--no-audit", "--no-fund", "--loglevel=error"])
        .current_dir(&dir)
        .env("PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD", "1")
        .output()
        .context("cannot run npm (install nodejs and npm)")?;
    if !out.status.success() {
        bail!(
            "`npm ci` in {} failed: {}\n  fix: check network access to the npm registry",
            dir.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    fs::write(&stamp, &lock).with_context(|| format!("cannot write {}", stamp.display()))?;
    Ok(())
}

// ---------------------------------------------------------------------------------------
// The MAVLink bridge test's Python environment

/// The virtualenv with pymavlink that `tests/tests/mavlink_bridge.rs` runs its peer in.
pub fn mavlink_venv_dir() -> PathBuf {
    target_dir().join("venv-mavlink")
}

/// Creates the venv and installs the pinned requirements, unless the copy of the
/// requirements it was made with (written last, so an interrupted setup is redone) is
/// the same as the repository's.
fn mavlink_venv() -> Result<()> {
    let venv = mavlink_venv_dir();
    let req = crate::root().join("tests/mavlink/requirements.txt");
    let stamp = venv.join("requirements.installed.txt");
    let python = venv.join("bin/python");
    let want = fs::read(&req).with_context(|| format!("cannot read {}", req.display()))?;
    if python.is_file() && fs::read(&stamp).is_ok_and(|have| have == want) {
        return Ok(());
    }
    eprintln!(
        "xtask setup: installing pymavlink (tests/mavlink/requirements.txt) into {}",
        venv.display()
    );
    if venv.exists() {
        fs::remove_dir_all(&venv).with_context(|| format!("cannot remove {}", venv.display()))?;
    }
    let run = |c: &mut Command, what: &str, fix: &str| -> Result<()> {
        let out = c.output().with_context(|| format!("cannot run {what}"))?;
        if !out.status.success() {
            bail!(
                "{what} failed: {}\n  fix: {fix}",
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
        Ok(())
    };
    run(
        Command::new("python3").args(["-m", "venv"]).arg(&venv),
        "`python3 -m venv`",
        "install python3-venv (sudo apt-get install -y python3-venv)",
    )?;
    run(
        Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
            ])
            .arg("-r")
            .arg(&req),
        "`pip install -r tests/mavlink/requirements.txt`",
        "check network access to PyPI",
    )?;
    fs::write(&stamp, &want).with_context(|| format!("cannot write {}", stamp.display()))?;
    Ok(())
}

// ---------------------------------------------------------------------------------------
// The ultralytics peer's Python environment (issue 17)

/// The virtualenv with ultralytics and torch that `tests/tests/ultralytics_export.rs` and
/// `tools/peer-ultralytics/train.py` run in: a link to [`ultralytics_venv_store`].
pub fn ultralytics_venv_dir() -> PathBuf {
    target_dir().join("venv-ultralytics")
}

/// The user's cache for what every checkout of the machine shares (the peer's venv,
/// mdBook): `$SKYWEAVE_CACHE_DIR`, else `$XDG_CACHE_HOME/skyweave`, else
/// `~/.cache/skyweave`, so that a clean clone (CI's) does not make them again.
pub fn cache_dir() -> PathBuf {
    let env_dir = |name: &str| {
        std::env::var_os(name)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    if let Some(dir) = env_dir("SKYWEAVE_CACHE_DIR") {
        return dir;
    }
    match env_dir("XDG_CACHE_HOME").or_else(|| env_dir("HOME").map(|h| h.join(".cache"))) {
        Some(cache) => cache.join("skyweave"),
        None => target_dir().join("cache"),
    }
}

/// Where the peer's venv really is: in the user's cache, shared by every checkout of the
/// machine, so that a clean clone (CI's) does not unpack 5 GB again.
fn ultralytics_venv_store() -> PathBuf {
    cache_dir().join("venv-ultralytics")
}

/// Runs `tools/peer-ultralytics/setup.sh` (the pinned requirements, torch without triton)
/// into the store unless its stamp, written last by it, holds the repository's
/// requirements; then points `target/venv-ultralytics` at the store.
fn ultralytics_venv() -> Result<()> {
    let store = ultralytics_venv_store();
    let dir = crate::root().join("tools/peer-ultralytics");
    let mut want = Vec::new();
    for f in ["requirements.txt", "requirements-torch-libs.txt"] {
        let p = dir.join(f);
        want.extend(fs::read(&p).with_context(|| format!("cannot read {}", p.display()))?);
    }
    // setup.sh writes the two files' text as `$(cat ...)` gives it: without the last newlines.
    while want.last() == Some(&b'\n') {
        want.pop();
    }
    let stamp = store.join("requirements.installed.txt");
    if !(store.join("bin/python").is_file() && fs::read(&stamp).is_ok_and(|have| have == want)) {
        if let Some(parent) = store.parent() {
            fs::create_dir_all(parent)
                .with_context(|| format!("cannot create {}", parent.display()))?;
        }
        let status = Command::new("bash")
            .arg(dir.join("setup.sh"))
            .env("VENV", &store)
            .stdout(Stdio::null())
            .status()
            .context("cannot run bash tools/peer-ultralytics/setup.sh")?;
        if !status.success() {
            bail!(
                "tools/peer-ultralytics/setup.sh failed ({status}; its error is above)\n  \
                 fix: check network access to PyPI and about 5 GB free under {}",
                store.display()
            );
        }
    }
    link_to(&ultralytics_venv_dir(), &store)
}

/// Makes `link` a symbolic link to `to`, replacing what was there (an older venv made in
/// place, a link elsewhere).
fn link_to(link: &Path, to: &Path) -> Result<()> {
    if fs::read_link(link).is_ok_and(|have| have == to) {
        return Ok(());
    }
    match fs::symlink_metadata(link) {
        Ok(m) if m.is_dir() => fs::remove_dir_all(link),
        Ok(_) => fs::remove_file(link),
        Err(_) => Ok(()),
    }
    .with_context(|| format!("cannot remove {}", link.display()))?;
    std::os::unix::fs::symlink(to, link)
        .with_context(|| format!("cannot link {} to {}", link.display(), to.display()))
}

// ---------------------------------------------------------------------------------------
// Debian packages

fn debian_packages(wanted: &[&'static str]) -> Result<()> {
    let missing: Vec<&str> = wanted
        .iter()
        .copied()
        .filter(|p| !dpkg_installed(p))
        .collect();
    if missing.is_empty() {
        return Ok(());
    }
    eprintln!(
        "xtask setup: installing Debian packages: {}",
        missing.join(" ")
    );
    let is_root = running_as_root();
    let apt = |args: &[&str]| -> Result<Output> {
        let mut c = if is_root {
            Command::new("apt-get")
        } else {
            let mut c = Command::new("sudo");
            c.args(["-n", "apt-get"]);
            c
        };
        c.args(args).env("DEBIAN_FRONTEND", "noninteractive");
        c.output().context("cannot run apt-get")
    };
    let mut install = vec!["install", "-y", "--no-install-recommends"];
    install.extend(&missing);
    let mut out = apt(&install)?;
    if !out.status.success() {
        // Package lists may be missing or stale (fresh containers): refresh once.
        apt(&["update"])?;
        out = apt(&install)?;
    }
    if !out.status.success() {
        bail!(
            "cannot install {}: {}\n  fix: run `sudo apt-get install -y {}`",
            missing.join(" "),
            String::from_utf8_lossy(&out.stderr).trim(),
            missing.join(" ")
        );
    }
    Ok(())
}

fn dpkg_installed(pkg: &str) -> bool {
    Command::new("dpkg-query")
        .args(["-W", "-f=${Status}", pkg])
        .stderr(Stdio::null())
        .output()
        .is_ok_and(|o| o.status.success() && o.stdout.ends_with(b"install ok installed"))
}

/// Whether we run as root, read from /proc (no libc dependency).
fn running_as_root() -> bool {
    fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("Uid:"))
                .and_then(|l| l.split_whitespace().nth(2).map(|euid| euid == "0"))
        })
        .unwrap_or(false)
}

// ---------------------------------------------------------------------------------------
// ONNX Runtime

fn wheel_for_this_machine() -> Result<&'static Wheel> {
    let arch = std::env::consts::ARCH;
    WHEELS
        .iter()
        .find(|w| w.arch == arch)
        .with_context(|| format!("no ONNX Runtime wheel known for CPU architecture {arch}"))
}

/// Checks an unpacked library cheaply (no hashing, this runs on every setup): ELF magic
/// and the pinned size.
fn check_lib(path: &Path, wheel: &Wheel) -> Result<()> {
    let mut f = fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let len = f.metadata()?.len();
    let mut magic = [0u8; 4];
    f.read_exact(&mut magic)
        .with_context(|| format!("{} is truncated", path.display()))?;
    if magic != *b"\x7fELF" {
        bail!("{} is not an ELF file", path.display());
    }
    if len != wheel.size {
        bail!(
            "{} has {len} bytes, expected {}",
            path.display(),
            wheel.size
        );
    }
    Ok(())
}

fn link_ok(link: &Path) -> bool {
    fs::read_link(link).is_ok_and(|t| t == Path::new(&lib_name()))
}

fn onnxruntime() -> Result<()> {
    let wheel = wheel_for_this_machine()?;
    let lib = bundled_ort_lib();
    let link = bundled_ort_link();
    if check_lib(&lib, wheel).is_ok() && link_ok(&link) {
        return Ok(());
    }

    let lib_dir = lib.parent().expect("lib has a parent");
    fs::create_dir_all(lib_dir).with_context(|| format!("cannot create {}", lib_dir.display()))?;
    remove_leftovers(lib_dir);
    remove_leftovers(&ort_dir().join("cache"));
    if check_lib(&lib, wheel).is_err() {
        eprintln!(
            "xtask setup: installing ONNX Runtime {ORT_VERSION} into {}",
            lib_dir.display()
        );
        let whl = cached_wheel(wheel)?;
        if let Err(e) = unpack(&whl, &lib, wheel) {
            // A damaged cached wheel: fetch it again, once.
            eprintln!("xtask setup: {e:#}; downloading the wheel again");
            let _ = fs::remove_file(&whl);
            let whl = cached_wheel(wheel)?;
            if let Err(e) = unpack(&whl, &lib, wheel) {
                let _ = fs::remove_file(&whl);
                return Err(e);
            }
        }
    }
    // Atomic symlink: make it under a temporary name, rename over the old one.
    let tmp = lib_dir.join(format!(".libonnxruntime.so.tmp.{}", std::process::id()));
    let _ = fs::remove_file(&tmp);
    std::os::unix::fs::symlink(lib_name(), &tmp)
        .with_context(|| format!("cannot create symlink {}", tmp.display()))?;
    fs::rename(&tmp, &link).with_context(|| format!("cannot create {}", link.display()))?;
    Ok(())
}

/// Removes temporaries (`.<name>.<pid>`) that an interrupted setup left behind, unless
/// that setup is still running.
fn remove_leftovers(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(name) = name.to_str() else { continue };
        let Some(pid) = name.rsplit('.').next().and_then(|p| p.parse::<u32>().ok()) else {
            continue;
        };
        if !name.starts_with('.') || Path::new(&format!("/proc/{pid}")).exists() {
            continue;
        }
        let p = e.path();
        let _ = if p.is_dir() {
            fs::remove_dir_all(&p)
        } else {
            fs::remove_file(&p)
        };
    }
}

/// The wheel in `target/onnxruntime/cache/`, downloaded with pip if not there yet.
fn cached_wheel(wheel: &Wheel) -> Result<PathBuf> {
    let cache = ort_dir().join("cache");
    let prefix = format!("onnxruntime-{ORT_VERSION}-");
    let find = |dir: &Path| -> Option<PathBuf> {
        fs::read_dir(dir)
            .ok()?
            .flatten()
            .map(|e| e.path())
            .find(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with(&prefix) && n.ends_with(".whl"))
            })
    };
    if let Some(p) = find(&cache) {
        return Ok(p);
    }
    // Download into a private directory, then rename: an interrupted download leaves
    // nothing that looks finished.
    let tmp = cache.join(format!(".download.{}", std::process::id()));
    let _ = fs::remove_dir_all(&tmp);
    fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    let mut c = Command::new("python3");
    c.args([
        "-m",
        "pip",
        "download",
        "--quiet",
        "--disable-pip-version-check",
    ])
    .args(["--no-deps", "--only-binary=:all:", "--implementation", "cp"])
    .args(["--python-version", WHEEL_PYTHON, "--abi", WHEEL_ABI]);
    for p in wheel.platforms {
        c.args(["--platform", p]);
    }
    c.arg("--dest")
        .arg(&tmp)
        .arg(format!("onnxruntime=={ORT_VERSION}"));
    let out = c.output().context(
        "cannot run python3 (needed to download ONNX Runtime): install python3 and python3-pip, \
         or set ORT_DYLIB_PATH to an existing libonnxruntime.so",
    )?;
    if !out.status.success() {
        let _ = fs::remove_dir_all(&tmp);
        bail!(
            "`pip download onnxruntime=={ORT_VERSION}` failed: {}\n  fix: check network access \
             to PyPI, or set ORT_DYLIB_PATH to an existing libonnxruntime.so",
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let got = find(&tmp).with_context(|| format!("pip left no wheel in {}", tmp.display()))?;
    let dest = cache.join(got.file_name().expect("a file"));
    fs::rename(&got, &dest).with_context(|| format!("cannot move wheel to {}", dest.display()))?;
    let _ = fs::remove_dir_all(&tmp);
    Ok(dest)
}

/// Unpacks only the library from `whl` to `lib` (via a temporary file and a rename), and
/// checks its size, ELF magic and SHA-256.
fn unpack(whl: &Path, lib: &Path, wheel: &Wheel) -> Result<()> {
    const SCRIPT: &str = r#"
import hashlib, shutil, sys, zipfile
whl, member, out = sys.argv[1:4]
h = hashlib.sha256()
with zipfile.ZipFile(whl) as z, z.open(member) as src, open(out, "wb") as dst:
    while True:
        b = src.read(1 << 20)
        if not b:
            break
        h.update(b)
        dst.write(b)
print(h.hexdigest())
"#;
    let dir = lib.parent().expect("lib has a parent");
    let tmp = dir.join(format!(".{}.tmp.{}", lib_name(), std::process::id()));
    let member = format!("onnxruntime/capi/{}", lib_name());
    let out = Command::new("python3")
        .args(["-c", SCRIPT])
        .arg(whl)
        .arg(&member)
        .arg(&tmp)
        .output()
        .context("cannot run python3 to unpack the wheel")?;
    let result = (|| {
        if !out.status.success() {
            bail!(
                "cannot unpack {member} from {}: {}",
                whl.display(),
                // The exception, not the traceback.
                String::from_utf8_lossy(&out.stderr)
                    .trim()
                    .lines()
                    .last()
                    .unwrap_or("python3 failed")
            );
        }
        let sha = String::from_utf8_lossy(&out.stdout).trim().to_string();
        check_lib(&tmp, wheel)?;
        if sha != wheel.sha256 {
            bail!(
                "{member} from {} has SHA-256 {sha}, expected {}",
                whl.display(),
                wheel.sha256
            );
        }
        fs::File::open(&tmp)?.sync_all()?;
        fs::rename(&tmp, lib).with_context(|| format!("cannot create {}", lib.display()))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}
