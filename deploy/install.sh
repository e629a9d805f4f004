#!/usr/bin/env bash
# Installs skyweave on a ground PC: release binaries, the bundled ONNX Runtime, configs,
# models and systemd units. Idempotent: files already in place are left alone, so running
# it again changes nothing. See deploy/README.md.
set -euo pipefail

usage() {
    cat <<'EOF'
usage: deploy/install.sh [options]

  --prefix DIR      install under DIR instead of / (a staging root: DIR/opt/skyweave,
                    DIR/etc/skyweave, DIR/etc/systemd/system); no user is created and
                    systemd is not reloaded
  --dry-run         print what would change, change nothing
  --bin-dir DIR     where the release binaries are (default: <repo>/target/release)
  --ort-lib FILE    ONNX Runtime library (default: the copy `cargo xtask setup` put in
                    <repo>/target/onnxruntime/lib/)
  --config FILE     deployment config installed as /etc/skyweave/skyweave.toml when that
                    does not exist yet (default: <repo>/configs/default.toml)
  --drones "IDS"    drone ids to enable per-drone units for (default: the [[drone]] ids
                    of the installed config)
  --allow-missing   skip service binaries that are not built (default: refuse)
  -h, --help        this text
EOF
}

ARGS=("$@")
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
TARGET_DIR=${CARGO_TARGET_DIR:-$REPO/target}
[[ $TARGET_DIR = /* ]] || TARGET_DIR=$REPO/$TARGET_DIR

PREFIX=/
DRY_RUN=0
BIN_DIR=$TARGET_DIR/release
ORT_LIB=$TARGET_DIR/onnxruntime/lib/libonnxruntime.so
CONFIG=$REPO/configs/default.toml
DRONES=
ALLOW_MISSING=0

die() { echo "install.sh: error: $*" >&2; exit 1; }

while (($#)); do
    case $1 in
        --prefix) PREFIX=${2:?--prefix needs a directory}; shift 2 ;;
        --prefix=*) PREFIX=${1#*=}; shift ;;
        --dry-run) DRY_RUN=1; shift ;;
        --bin-dir) BIN_DIR=${2:?--bin-dir needs a directory}; shift 2 ;;
        --bin-dir=*) BIN_DIR=${1#*=}; shift ;;
        --ort-lib) ORT_LIB=${2:?--ort-lib needs a file}; shift 2 ;;
        --ort-lib=*) ORT_LIB=${1#*=}; shift ;;
        --config) CONFIG=${2:?--config needs a file}; shift 2 ;;
        --config=*) CONFIG=${1#*=}; shift ;;
        --drones) DRONES=${2?--drones needs a list}; shift 2 ;;
        --drones=*) DRONES=${1#*=}; shift ;;
        --allow-missing) ALLOW_MISSING=1; shift ;;
        -h|--help) usage; exit 0 ;;
        *) usage >&2; die "unknown option '$1'" ;;
    esac
done

# Installed paths, as the units name them.
OPT=/opt/skyweave
ETC=/etc/skyweave
UNIT_DIR=/etc/systemd/system
SYSUSERS=/etc/sysusers.d/skyweave.conf
USER_NAME=skyweave

# The destination root; "" for /.
DEST=${PREFIX%/}
if [[ -n $DEST ]]; then
    [[ $DEST = /* ]] || DEST=$PWD/$DEST
fi

# One per service unit; a per-drone unit is a template named skyweave-<svc>@.service.
SERVICES=(ingest detector global-tracker console)
PER_DRONE=(tracker localizer guidance)
# Installed when built, never required. skyweave-gateway's unit is installed but not wanted
# by skyweave.target: a site of a multi-site station enables it (`systemctl enable
# skyweave-gateway.service`) once its [gateway] section and certificates are in place.
TOOLS=(skyweave skyweave-eval skyweave-mavlink skyweave-gateway)
# Per-drone units installed but not enabled: an operator enables them for the drones that
# need them (`systemctl enable skyweave-mavlink@3.service`), and re-installs keep the links.
OPT_IN_PER_DRONE=(mavlink)

CHANGED=0

# note WHAT: counts a change and says it (as "would: ..." under --dry-run).
note() {
    CHANGED=$((CHANGED + 1))
    if ((DRY_RUN)); then echo "would: $*"; else echo "+ $*"; fi
}

# put SRC DST MODE: installs SRC as DEST/DST unless an identical file is there; atomically
# (a temporary beside it, then a rename), so a running binary is never written in place.
put() {
    local src=$1 dst=$DEST$2 mode=$3
    [[ -f $src ]] || die "missing $src"
    if [[ -f $dst && ! -L $dst ]] && cmp -s "$src" "$dst" \
        && [[ $(stat -c %a "$dst") = "$mode" ]]; then
        return 0
    fi
    note install -m "$mode" "$src" "$dst"
    if ((!DRY_RUN)); then
        install -D -m "$mode" "$src" "$dst.new.$$"
        mv -f "$dst.new.$$" "$dst"
    fi
}

# link TARGET PATH: makes DEST/PATH a symlink to TARGET unless it already is one.
link() {
    local target=$1 path=$DEST$2
    if [[ -L $path && $(readlink "$path") = "$target" ]]; then
        return 0
    fi
    note ln -sfn "$target" "$path"
    if ((!DRY_RUN)); then
        mkdir -p "$(dirname "$path")"
        ln -sfn "$target" "$path.new.$$"
        mv -fT "$path.new.$$" "$path"
    fi
}

# unlink PATH: removes DEST/PATH.
unlink_path() {
    note rm -f "$DEST$1"
    ((DRY_RUN)) || rm -f "$DEST$1"
}

# run CMD...: runs a command that changes the system (only when installing into /).
run() {
    note "$@"
    ((DRY_RUN)) || "$@"
}

# ---- check the inputs before touching anything

[[ -d $BIN_DIR ]] || die "no binaries in $BIN_DIR; fix: cargo build --release --workspace --bins"
missing=()
for s in "${SERVICES[@]}" "${PER_DRONE[@]}"; do
    [[ -x $BIN_DIR/skyweave-$s ]] || missing+=("skyweave-$s")
done
if ((${#missing[@]})); then
    if ((ALLOW_MISSING)); then
        echo "install.sh: warning: not built, skipped: ${missing[*]}" >&2
    else
        die "not built in $BIN_DIR: ${missing[*]}; fix: cargo build --release --workspace --bins (or --allow-missing)"
    fi
fi

[[ -e $ORT_LIB ]] || die "no ONNX Runtime at $ORT_LIB; fix: cargo xtask setup (or --ort-lib FILE)"
ORT_REAL=$(readlink -f "$ORT_LIB")
[[ $(head -c 4 "$ORT_REAL" | od -An -tx1 | tr -d ' \n') = 7f454c46 ]] \
    || die "$ORT_REAL is not an ELF shared library"
ORT_NAME=$(basename "$ORT_REAL")   # libonnxruntime.so.<version>

# The config the services will read: the one already installed, else --config.
if [[ -f $DEST$ETC/skyweave.toml ]]; then
    EFFECTIVE_CONFIG=$DEST$ETC/skyweave.toml
else
    [[ -f $CONFIG ]] || die "no config at $CONFIG; fix: --config FILE"
    EFFECTIVE_CONFIG=$CONFIG
fi

if [[ -z $DRONES ]]; then
    # `id = N` lines of [[drone]] tables (not of their sub-tables).
    DRONES=$(awk '
        /^[[:space:]]*\[/ { in_drone = ($0 ~ /^[[:space:]]*\[\[[[:space:]]*drone[[:space:]]*\]\]/); next }
        in_drone && /^[[:space:]]*id[[:space:]]*=/ {
            sub(/^[^=]*=[[:space:]]*/, ""); sub(/[[:space:]]*(#.*)?$/, ""); print
        }' "$EFFECTIVE_CONFIG" | tr '\n' ' ')
    [[ -n ${DRONES// } ]] || die "no [[drone]] ids found in $EFFECTIVE_CONFIG; fix: --drones \"1 2 3 4\""
fi
for d in $DRONES; do
    [[ $d =~ ^[0-9]+$ ]] || die "drone id '$d' is not a number"
done

if [[ -z $DEST ]] && ((!DRY_RUN)) && ((EUID != 0)); then
    die "installing into / needs root; fix: sudo $0 ${ARGS[*]} (or --prefix DIR / --dry-run)"
fi

# ---- binaries and the ONNX Runtime

for s in "${SERVICES[@]}" "${PER_DRONE[@]}"; do
    if [[ -x $BIN_DIR/skyweave-$s ]]; then
        put "$BIN_DIR/skyweave-$s" "$OPT/bin/skyweave-$s" 755
    fi
done
for t in "${TOOLS[@]}"; do
    if [[ -x $BIN_DIR/$t ]]; then
        put "$BIN_DIR/$t" "$OPT/bin/$t" 755
    fi
done
put "$ORT_REAL" "$OPT/lib/$ORT_NAME" 644
link "$ORT_NAME" "$OPT/lib/libonnxruntime.so"

# ---- configs, models, docs

while IFS= read -r -d '' f; do
    put "$f" "$OPT/share/configs/${f#"$REPO"/configs/}" 644
done < <(find "$REPO/configs" -type f -name '*.toml' -print0 2>/dev/null | sort -z)
if [[ -d $REPO/models ]]; then
    while IFS= read -r -d '' f; do
        put "$f" "$OPT/share/models/${f#"$REPO"/models/}" 644
    done < <(find "$REPO/models" -type f \( -name '*.onnx' -o -name '*.md' -o -name '*.json' -o -name '*.txt' \) -print0 | sort -z)
fi
put "$REPO/deploy/README.md" "$OPT/share/doc/README.md" 644

# The operator's config is never overwritten: a differing new one goes beside it.
if [[ ! -f $DEST$ETC/skyweave.toml ]]; then
    put "$CONFIG" "$ETC/skyweave.toml" 644
elif ! cmp -s "$CONFIG" "$DEST$ETC/skyweave.toml"; then
    put "$CONFIG" "$ETC/skyweave.toml.new" 644
    echo "install.sh: note: $ETC/skyweave.toml differs from $CONFIG; kept it, new one at $ETC/skyweave.toml.new" >&2
fi

# The services' environment, read by every unit (EnvironmentFile=): where ONNX Runtime is,
# and the log level. Never overwritten either, like the config.
ENV_FILE=$(mktemp)
trap 'rm -f "$ENV_FILE"' EXIT
cat >"$ENV_FILE" <<EOF_ENV
# Environment of every skyweave service (EnvironmentFile= in each unit). Installed once by
# deploy/install.sh and then yours: a re-install puts a differing new one beside it.
ORT_DYLIB_PATH=/opt/skyweave/lib/libonnxruntime.so
RUST_LOG=info
EOF_ENV
if [[ ! -f $DEST$ETC/skyweave.env ]]; then
    put "$ENV_FILE" "$ETC/skyweave.env" 644
elif ! cmp -s "$ENV_FILE" "$DEST$ETC/skyweave.env"; then
    put "$ENV_FILE" "$ETC/skyweave.env.new" 644
    echo "install.sh: note: $ETC/skyweave.env differs from the one this install writes; kept it, new one at $ETC/skyweave.env.new" >&2
fi

# ---- user and units

put "$REPO/deploy/sysusers.d/skyweave.conf" "$SYSUSERS" 644
for u in "$REPO"/deploy/systemd/*.service "$REPO"/deploy/systemd/*.target; do
    put "$u" "$UNIT_DIR/$(basename "$u")" 644
done

# Per-drone instances are wanted by skyweave.target, like `systemctl enable` would do;
# instances of drones no longer in the config are dropped.
WANTS=$UNIT_DIR/skyweave.target.wants
want=()
for d in $DRONES; do
    for s in "${PER_DRONE[@]}"; do
        want+=("skyweave-$s@$d.service")
    done
done
for u in "${want[@]}"; do
    link "$UNIT_DIR/${u%%@*}@.service" "$WANTS/$u"
done
if [[ -d $DEST$WANTS ]]; then
    for l in "$DEST$WANTS"/skyweave-*@*.service; do
        [[ -L $l ]] || continue
        n=$(basename "$l")
        s=${n#skyweave-}
        [[ " ${OPT_IN_PER_DRONE[*]} " = *" ${s%%@*} "* ]] && continue
        [[ " ${want[*]} " = *" $n "* ]] || unlink_path "$WANTS/$n"
    done
fi

if [[ -z $DEST ]]; then
    if ! getent passwd "$USER_NAME" >/dev/null; then
        if command -v systemd-sysusers >/dev/null; then
            run systemd-sysusers "$SYSUSERS"
        else
            run useradd --system --home-dir /var/lib/skyweave --no-create-home \
                --shell /usr/sbin/nologin --user-group "$USER_NAME"
        fi
    fi
    if ((CHANGED)) && [[ -d /run/systemd/system ]]; then
        run systemctl daemon-reload
    fi
fi

if ((DRY_RUN)); then
    echo "install.sh: dry run: $CHANGED change(s) would be made under ${DEST:-/}"
elif ((CHANGED)); then
    echo "install.sh: $CHANGED change(s) made under ${DEST:-/}; drones: $DRONES"
    [[ -n $DEST ]] || echo "install.sh: start with: systemctl start skyweave.target (restart it to pick up new binaries)"
else
    echo "install.sh: everything already in place under ${DEST:-/}"
fi
