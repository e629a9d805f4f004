#!/usr/bin/env bash
# Checks of deploy/: `cargo xtask test` runs both.
#
#   deploy/test.sh install   install.sh --dry-run writes nothing and lists every change;
#                            a staging install (--prefix) puts everything in place; a
#                            second one changes nothing; the units carry the shared policy
#   deploy/test.sh verify    `systemd-analyze verify` on the staged units; exits 77
#                            (skipped, not passed) where systemd-analyze is missing
set -euo pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
INSTALL=$REPO/deploy/install.sh
EXIT_SKIP=77

TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT

fail() { echo "deploy/test.sh: FAIL: $*" >&2; exit 1; }

SERVICES=(ingest detector global-tracker console)
PER_DRONE=(tracker localizer guidance)
# Per-drone units install.sh installs without enabling them.
OPT_IN_PER_DRONE=(mavlink)
# Units install.sh installs without enabling them (a multi-site station's gateway).
OPT_IN=(gateway)
DRONES=(1 2 7)

# Stand-ins for a release build: executables, an ELF-looking ORT library, a config.
fixtures() {
    mkdir -p "$TMP/bin" "$TMP/ort"
    for s in "${SERVICES[@]}" "${PER_DRONE[@]}" "${OPT_IN_PER_DRONE[@]}" "${OPT_IN[@]}"; do
        printf '#!/bin/sh\nexit 0\n' >"$TMP/bin/skyweave-$s"
        chmod 755 "$TMP/bin/skyweave-$s"
    done
    printf '\177ELFstub' >"$TMP/ort/libonnxruntime.so.1.31.1"
    ln -sfn libonnxruntime.so.1.31.1 "$TMP/ort/libonnxruntime.so"
    {
        echo '[fabric]'
        echo 'rate_hz = 30.0'
        for d in "${DRONES[@]}"; do
            printf '\n[[drone]]\nid = %s # a comment\n\n[drone.camera]\nwidth = 640\n' "$d"
        done
        printf '\n[[service]]\nname = "x"\nprogram = "x"\n'
    } >"$TMP/config.toml"
}

install_args() {
    echo --prefix "$1" --bin-dir "$TMP/bin" --ort-lib "$TMP/ort/libonnxruntime.so" \
        --config "$TMP/config.toml"
}

check_units_policy() {
    local u
    for u in "$REPO"/deploy/systemd/*.service; do
        for line in Restart=on-failure RestartSec=200ms StartLimitBurst=5 \
            StartLimitIntervalSec=10s KillSignal=SIGTERM User=skyweave \
            EnvironmentFile=/etc/skyweave/skyweave.env WorkingDirectory=/opt/skyweave/share \
            Type=notify NotifyAccess=main WatchdogSec=3s WatchdogSignal=SIGKILL \
            WantedBy=skyweave.target PartOf=skyweave.target; do
            grep -qx "$line" "$u" || fail "$(basename "$u") lacks '$line'"
        done
        local name svc
        name=$(basename "$u" .service)
        svc=${name#skyweave-}
        svc=${svc%@}
        local exec="ExecStart=/opt/skyweave/bin/skyweave-$svc --config /etc/skyweave/skyweave.toml"
        [[ $name = *@ ]] && exec+=" --drone %i"
        grep -qxF "$exec" "$u" || fail "$(basename "$u"): ExecStart is not '$exec'"
    done
    for s in "${SERVICES[@]}"; do
        [[ -f $REPO/deploy/systemd/skyweave-$s.service ]] || fail "no unit skyweave-$s.service"
        grep -q "^Wants=.*skyweave-$s.service" "$REPO/deploy/systemd/skyweave.target" \
            || fail "skyweave.target does not want skyweave-$s.service"
    done
    for s in "${PER_DRONE[@]}" "${OPT_IN_PER_DRONE[@]}"; do
        [[ -f $REPO/deploy/systemd/skyweave-$s@.service ]] || fail "no unit skyweave-$s@.service"
    done
}

test_install() {
    fixtures
    check_units_policy
    local root=$TMP/root out
    # shellcheck disable=SC2046
    out=$("$INSTALL" --dry-run $(install_args "$root")) || fail "install.sh --dry-run failed: $out"
    [[ ! -e $root ]] || fail "--dry-run wrote into $root"
    for want in /opt/skyweave/bin/skyweave-ingest /opt/skyweave/lib/libonnxruntime.so.1.31.1 \
        /etc/skyweave/skyweave.toml /etc/systemd/system/skyweave.target \
        /etc/systemd/system/skyweave-tracker@.service \
        /etc/systemd/system/skyweave.target.wants/skyweave-guidance@7.service; do
        grep -q -- "$root$want" <<<"$out" || fail "--dry-run does not mention $want:"$'\n'"$out"
    done

    # shellcheck disable=SC2046
    out=$("$INSTALL" $(install_args "$root")) || fail "staging install failed: $out"
    [[ -x $root/opt/skyweave/bin/skyweave-global-tracker ]] || fail "binary not installed"
    [[ $(readlink "$root/opt/skyweave/lib/libonnxruntime.so") = libonnxruntime.so.1.31.1 ]] \
        || fail "libonnxruntime.so link wrong"
    cmp -s "$TMP/config.toml" "$root/etc/skyweave/skyweave.toml" || fail "config not installed"
    grep -qx 'ORT_DYLIB_PATH=/opt/skyweave/lib/libonnxruntime.so' "$root/etc/skyweave/skyweave.env" \
        || fail "skyweave.env does not name the installed ONNX Runtime"
    # Every unit's EnvironmentFile and WorkingDirectory exist in the installed layout.
    [[ -d $root/opt/skyweave/share/configs ]] || fail "no share/configs (the units' WorkingDirectory)"
    local wants=$root/etc/systemd/system/skyweave.target.wants n
    n=$(find "$wants" -maxdepth 1 -type l | wc -l)
    ((n == ${#DRONES[@]} * ${#PER_DRONE[@]})) || fail "$n instance links, expected $((${#DRONES[@]} * ${#PER_DRONE[@]}))"
    [[ $(readlink "$wants/skyweave-tracker@2.service") = /etc/systemd/system/skyweave-tracker@.service ]] \
        || fail "instance link wrong"
    [[ -z $(find "$root" -name '*.new.*') ]] || fail "temporary files left behind"

    # shellcheck disable=SC2046
    out=$("$INSTALL" $(install_args "$root")) || fail "second install failed: $out"
    grep -q "everything already in place" <<<"$out" || fail "second install changed things:"$'\n'"$out"
    # shellcheck disable=SC2046
    out=$("$INSTALL" --dry-run $(install_args "$root")) || fail "dry run after install failed"
    grep -q " 0 change(s)" <<<"$out" || fail "dry run after install lists changes:"$'\n'"$out"

    [[ -x $root/opt/skyweave/bin/skyweave-mavlink ]] || fail "skyweave-mavlink not installed"
    [[ ! -e $wants/skyweave-mavlink@1.service ]] || fail "the MAVLink bridge was enabled unasked"
    for s in "${OPT_IN[@]}"; do
        [[ -x $root/opt/skyweave/bin/skyweave-$s ]] || fail "skyweave-$s not installed"
        [[ -f $root/etc/systemd/system/skyweave-$s.service ]] || fail "skyweave-$s.service not installed"
        [[ ! -e $wants/skyweave-$s.service ]] || fail "skyweave-$s.service was enabled unasked"
        ! grep -q "skyweave-$s.service" "$REPO/deploy/systemd/skyweave.target" \
            || fail "skyweave.target wants skyweave-$s.service"
    done
    # An operator's `systemctl enable skyweave-mavlink@1.service` survives a re-install.
    ln -s /etc/systemd/system/skyweave-mavlink@.service "$wants/skyweave-mavlink@1.service"

    # An operator's edited config is kept; a dropped drone loses its instances.
    echo '# edited' >>"$root/etc/skyweave/skyweave.toml"
    # shellcheck disable=SC2046
    out=$("$INSTALL" $(install_args "$root") --drones "1 2" 2>&1) || fail "re-install failed: $out"
    grep -q '# edited' "$root/etc/skyweave/skyweave.toml" || fail "operator config overwritten"
    echo 'RUST_LOG=debug' >>"$root/etc/skyweave/skyweave.env"
    # shellcheck disable=SC2046
    "$INSTALL" $(install_args "$root") --drones "1 2" >/dev/null 2>&1 || fail "re-install failed"
    grep -qx 'RUST_LOG=debug' "$root/etc/skyweave/skyweave.env" || fail "operator env file overwritten"
    [[ -f $root/etc/skyweave/skyweave.env.new ]] || fail "no skyweave.env.new"
    [[ -f $root/etc/skyweave/skyweave.toml.new ]] || fail "no skyweave.toml.new"
    [[ ! -e $wants/skyweave-tracker@7.service ]] || fail "instance of dropped drone 7 kept"
    [[ -L $wants/skyweave-mavlink@1.service ]] || fail "re-install removed an enabled MAVLink bridge"

    # Missing binaries are refused unless --allow-missing.
    rm "$TMP/bin/skyweave-detector"
    # shellcheck disable=SC2046
    if "$INSTALL" --dry-run $(install_args "$TMP/root2") >/dev/null 2>&1; then
        fail "install.sh accepted a missing binary"
    fi
    # shellcheck disable=SC2046
    "$INSTALL" --dry-run --allow-missing $(install_args "$TMP/root2") >/dev/null 2>&1 \
        || fail "--allow-missing did not help"
    echo "deploy/test.sh: install checks passed"
}

test_verify() {
    if ! command -v systemd-analyze >/dev/null; then
        echo "deploy/test.sh: SKIPPED: systemd-analyze not found; the units were NOT verified" >&2
        exit "$EXIT_SKIP"
    fi
    fixtures
    local root=$TMP/verify-root
    # shellcheck disable=SC2046
    "$INSTALL" $(install_args "$root") >/dev/null || fail "staging install failed"
    # The system's own units (sysinit.target, ...) that ours depend on, inside the root.
    local sys
    for sys in /usr/lib/systemd/system /lib/systemd/system; do
        if [[ -d $sys ]]; then
            mkdir -p "$root/usr/lib/systemd"
            cp -a "$sys" "$root/usr/lib/systemd/"
            break
        fi
    done
    local units=() u d
    for u in "$root"/etc/systemd/system/skyweave*.service "$root"/etc/systemd/system/skyweave.target; do
        [[ $u = *@.service ]] && continue
        units+=("$u")
    done
    for d in "${DRONES[@]}"; do
        for u in "${PER_DRONE[@]}"; do
            units+=("$root/etc/systemd/system/skyweave.target.wants/skyweave-$u@$d.service")
        done
    done
    # Opt-in units are not enabled: verify one instance of each, as enabling would make it.
    for u in "${OPT_IN_PER_DRONE[@]}"; do
        ln -s "skyweave-$u@.service" "$root/etc/systemd/system/skyweave-$u@${DRONES[0]}.service"
        units+=("$root/etc/systemd/system/skyweave-$u@${DRONES[0]}.service")
    done
    local version out rc=0
    version=$(systemd-analyze --version | awk 'NR == 1 { print $2 }')
    out=$(systemd-analyze verify --man=no --root="$root" "${units[@]}" 2>&1) || rc=$?
    if ((version < 254)); then
        # RestartSteps= and RestartMaxDelaySec= are systemd 254's; older ones ignore them.
        echo "deploy/test.sh: note: systemd $version < 254 does not know RestartSteps=/RestartMaxDelaySec=; those two keys not checked"
        out=$(grep -vE "Unknown key( name)? '(RestartSteps|RestartMaxDelaySec)'" <<<"$out" || true)
    fi
    if ((rc != 0)) || [[ -n $out ]]; then
        fail "systemd-analyze verify (exit $rc):"$'\n'"$out"
    fi
    echo "deploy/test.sh: systemd-analyze verify passed (systemd $version, ${#units[@]} units)"
}

case ${1:-all} in
    install) test_install ;;
    verify) test_verify ;;
    all) test_install; test_verify ;;
    *) echo "usage: deploy/test.sh [install|verify|all]" >&2; exit 2 ;;
esac
