#!/usr/bin/env bash
# SocketCAN (vcan0, CAN FD mtu) for machines without the vcan kernel module:
# boots Debian sid's User-Mode Linux with the host's / as its root (hostfs), loads
# can, can-raw, can-dev and vcan there, creates vcan0 and runs a command inside.
#
#   tools/uml_vcan.sh prepare            download + prepare into the cache, print its path
#   tools/uml_vcan.sh run -- CMD ARGS... boot UML, set up vcan0, run CMD in the caller's
#                                        working directory and environment, power off;
#                                        exits with CMD's exit code
#
# Environment:
#   AMT_UML_CACHE    cache dir (default $HOME/.cache/amt-hil-uml); survives between runs
#   AMT_UML_TIMEOUT  seconds one `run` may take, boot to poweroff (default 300)
#   AMT_UML_MEM      UML memory (default 1024M)
#   AMT_UML_MIRROR   Debian mirror (default http://deb.debian.org/debian), suite sid
#   AMT_UML_TMPDIR   host dir for UML's memory file (must allow exec; default: auto)
#   AMT_UML_KEEP=1   keep the run dir (boot log, init script) for debugging
#
# Exit codes of `run`: CMD's own code; 124 if the run timed out; 125 if this tool
# failed (prepare, boot, module or vcan set-up). Messages start with "uml_vcan:".
#
# Why these parts (measured on the project's machines): bookworm's and trixie's UML
# panic on this CPU ("ptrace set fp regs failed"), sid's works but needs glibc >= 2.38,
# so sid's libc6 is unpacked next to it and the binary is patchelf'ed onto it (running
# it through ld.so does not work: UML re-executes /proc/self/exe). The set-up inside
# UML uses sid's static busybox (insmod, ip, mount, poweroff), so it depends on no
# host tool but bash; can-utils come from the host or, if absent, from sid's .deb.
set -euo pipefail

PROG=uml_vcan
CACHE=${AMT_UML_CACHE:-$HOME/.cache/amt-hil-uml}
MIRROR=${AMT_UML_MIRROR:-http://deb.debian.org/debian}
SUITE=sid
TIMEOUT=${AMT_UML_TIMEOUT:-300}
MEM=${AMT_UML_MEM:-1024M}
FORMAT=1                                   # bump when the cache layout changes
CAN_TOOLS=(candump cansend log2asc)
MODULES=(can can-raw vcan)                 # can-dev comes in as vcan's dependency

say() { printf '%s: %s\n' "$PROG" "$*" >&2; }
die() { printf '%s: error: %s\n' "$PROG" "$*" >&2; exit 125; }

usage() {
    sed -n '2,22p' "$0" | sed 's/^# \{0,1\}//' >&2
    exit 2
}

case "$CACHE" in
    *[[:space:]]*) die "cache dir '$CACHE' contains whitespace (it goes on the UML kernel command line); set AMT_UML_CACHE" ;;
    /*) ;;
    *) CACHE="$PWD/$CACHE" ;;
esac

host_has_can_utils() {
    local t
    for t in "${CAN_TOOLS[@]}"; do command -v "$t" >/dev/null 2>&1 || return 1; done
}

# --- cache state -------------------------------------------------------------------

uml_ready() {
    [[ -f "$CACHE/uml.ready" ]] && [[ "$(sed -n 's/^format=//p' "$CACHE/uml.ready")" == "$FORMAT" ]] \
        && [[ -x "$CACHE/bin/linux" && -x "$CACHE/bin/busybox" && -s "$CACHE/modules/order" ]]
}

can_utils_ready() {
    host_has_can_utils || [[ -f "$CACHE/can-utils.ready" && -x "$CACHE/can-utils/usr/bin/candump" ]]
}

# --- download ----------------------------------------------------------------------

apt_download() {   # apt_download PKG... -> .debs in $CACHE/apt/debs
    command -v apt-get >/dev/null || die "download failed: apt-get not found (needed to fetch $* from Debian $SUITE)"
    command -v dpkg-deb >/dev/null || die "download failed: dpkg-deb not found (needed to unpack $*)"
    local A="$CACHE/apt"
    rm -rf "$A"
    mkdir -p "$A/sources" "$A/prefs" "$A/lists/partial" "$A/cache/archives/partial" "$A/debs"
    echo "deb $MIRROR $SUITE main" >"$A/sources/amt-uml-$SUITE.list"
    : >"$A/status"
    local opts=(
        -o Dir::Etc::SourceList=/dev/null -o "Dir::Etc::SourceParts=$A/sources"
        -o Dir::Etc::Preferences=/dev/null -o "Dir::Etc::PreferencesParts=$A/prefs"
        -o "Dir::State::Lists=$A/lists" -o "Dir::Cache=$A/cache" -o "Dir::State::status=$A/status"
        -o Debug::NoLocking=1 -o APT::Architecture=amd64 -o APT::Architectures=amd64
        -o Acquire::Languages=none -o Acquire::IndexTargets::deb::Contents-deb::DefaultEnabled=false
    )
    [[ $EUID -eq 0 ]] && opts+=(-o APT::Sandbox::User=root)
    say "downloading the Debian $SUITE package index from $MIRROR"
    if ! apt-get "${opts[@]}" -q update >"$A/update.log" 2>&1 || grep -qE '^(E:|W: Failed to fetch)' "$A/update.log"; then
        tail -n 15 "$A/update.log" >&2
        die "download failed: 'apt-get update' for '$MIRROR $SUITE main' (no network? proxy? see the apt output above)"
    fi
    say "downloading $*"
    if ! (cd "$A/debs" && apt-get "${opts[@]}" -q download "$@") >"$A/download.log" 2>&1; then
        tail -n 15 "$A/download.log" >&2
        die "download failed: 'apt-get download $*' from $SUITE (see the apt output above)"
    fi
}

unpack() {   # unpack PKG DEST: the downloaded PKG_*.deb -> DEST (replaced)
    local deb
    deb=$(ls "$CACHE/apt/debs/$1"_*.deb 2>/dev/null | head -n 1)
    [[ -n "$deb" ]] || die "download failed: no $1 .deb in $CACHE/apt/debs after apt-get download"
    rm -rf "$2.tmp" "$2"
    dpkg-deb -x "$deb" "$2.tmp" || die "unpack failed: dpkg-deb -x $deb"
    mv "$2.tmp" "$2"
    basename "$deb" .deb
}

# --- patchelf ------------------------------------------------------------------------

find_patchelf() {
    if command -v patchelf >/dev/null 2>&1; then command -v patchelf; return; fi
    local pe="$CACHE/tools/patchelf/bin/patchelf"
    if [[ ! -x "$pe" ]]; then
        local py here
        here=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
        for py in python3 "$here/.venv/bin/python"; do
            if "$py" -m pip --version >/dev/null 2>&1; then
                say "patchelf is not installed; installing the PyPI 'patchelf' wheel (static binary) into $CACHE/tools/patchelf"
                rm -rf "$CACHE/tools/patchelf"; mkdir -p "$CACHE/tools"
                if "$py" -m pip install -q --disable-pip-version-check --no-warn-script-location \
                        --target "$CACHE/tools/patchelf" patchelf >"$CACHE/tools/pip.log" 2>&1; then
                    break
                fi
                tail -n 5 "$CACHE/tools/pip.log" >&2
            fi
        done
    fi
    [[ -x "$pe" ]] || die "patchelf failed: patchelf is not installed and 'pip install patchelf' did not work; install it (apt-get install patchelf, or pip install patchelf) and rerun"
    echo "$pe"
}

# --- prepare -----------------------------------------------------------------------

prepare_locked() {
    local want=()
    uml_ready || want+=(user-mode-linux libc6 busybox-static)
    can_utils_ready || want+=(can-utils)
    [[ ${#want[@]} -eq 0 ]] && return 0

    apt_download "${want[@]}"
    local P="$CACHE/pkg" versions=()
    mkdir -p "$P"

    if [[ " ${want[*]} " == *" can-utils "* ]]; then
        versions+=("$(unpack can-utils "$CACHE/can-utils")")
        local t
        for t in "${CAN_TOOLS[@]}"; do
            [[ -x "$CACHE/can-utils/usr/bin/$t" ]] || die "unpack failed: the can-utils .deb has no usr/bin/$t"
            "$CACHE/can-utils/usr/bin/$t" -h >/dev/null 2>&1 || [[ $? -ne 127 ]] \
                || die "can-utils from $SUITE do not run on this host (missing libraries? try: ldd $CACHE/can-utils/usr/bin/$t)"
        done
        printf 'format=%s\n%s\n' "$FORMAT" "${versions[-1]}" >"$CACHE/can-utils.ready"
    fi

    if [[ " ${want[*]} " == *" user-mode-linux "* ]]; then
        rm -f "$CACHE/uml.ready"
        versions+=("$(unpack user-mode-linux "$P/user-mode-linux")")
        versions+=("$(unpack libc6 "$CACHE/libc")")
        versions+=("$(unpack busybox-static "$P/busybox")")
        mkdir -p "$CACHE/bin"

        # busybox (static) for the set-up inside UML
        [[ -x "$P/busybox/usr/bin/busybox" ]] || die "unpack failed: busybox-static has no usr/bin/busybox"
        cp "$P/busybox/usr/bin/busybox" "$CACHE/bin/busybox"

        # the UML kernel binary, pointed at sid's glibc
        local libdir="$CACHE/libc/usr/lib/x86_64-linux-gnu" ld
        [[ -d "$libdir" ]] || libdir="$CACHE/libc/lib/x86_64-linux-gnu"
        ld="$libdir/ld-linux-x86-64.so.2"
        [[ -e "$ld" && -e "$libdir/libc.so.6" ]] || die "unpack failed: no ld-linux-x86-64.so.2/libc.so.6 in the libc6 .deb (looked in $libdir)"
        local src="$P/user-mode-linux/usr/bin/linux.uml"
        [[ -x "$src" ]] || src=$(find "$P/user-mode-linux/usr/bin" -name 'linux*' -type f | head -n 1)
        [[ -n "$src" && -x "$src" ]] || die "unpack failed: no UML kernel binary (usr/bin/linux.uml) in the user-mode-linux .deb"
        local pe
        pe=$(find_patchelf)
        cp "$src" "$CACHE/bin/linux.tmp"
        "$pe" --set-interpreter "$ld" --set-rpath "$libdir" "$CACHE/bin/linux.tmp" \
            || die "patchelf failed: $pe --set-interpreter $ld --set-rpath $libdir on $src"
        local kver
        kver=$("$CACHE/bin/linux.tmp" --version 2>&1 | head -n 1) \
            || die "patchelf failed: the patched UML binary does not start: $kver"
        [[ "$kver" =~ ^[0-9]+\.[0-9]+ ]] || die "patchelf failed: the patched UML binary printed '$kver' for --version"
        mv "$CACHE/bin/linux.tmp" "$CACHE/bin/linux"

        # the CAN modules, with their dependencies, in load order, decompressed
        local mdir="$P/user-mode-linux/usr/lib/uml/modules/$kver"
        [[ -f "$mdir/modules.dep" ]] || die "unpack failed: no module tree $mdir (modules.dep) for kernel $kver"
        rm -rf "$CACHE/modules"; mkdir -p "$CACHE/modules"
        local order=() m
        add_module() {   # depth-first: dependencies first
            local rel="$1" line deps d
            line=$(grep -E "^(kernel/)?${rel//./\\.}:" "$mdir/modules.dep" | head -n 1) || true
            deps=${line#*:}
            for d in $deps; do add_module "$d"; done
            [[ " ${order[*]-} " == *" $rel "* ]] || order+=("$rel")
        }
        for m in "${MODULES[@]}"; do
            local rel
            rel=$(grep -oE "^[^:]*/$m\.ko(\.(xz|zst|gz))?:" "$mdir/modules.dep" | head -n 1 | tr -d :) \
                || die "unpack failed: module $m not found in $mdir/modules.dep"
            add_module "$rel"
        done
        : >"$CACHE/modules/order"
        for m in "${order[@]}"; do
            local f="$mdir/$m" out
            out="$CACHE/modules/$(basename "${m%.xz}")"; out=${out%.zst}; out=${out%.gz}
            [[ -f "$f" ]] || die "unpack failed: module file $f missing"
            case "$f" in
                *.ko) cp "$f" "$out" ;;
                *.xz) xz -dc "$f" >"$out" 2>/dev/null || python3 -c 'import lzma,sys;sys.stdout.buffer.write(lzma.open(sys.argv[1]).read())' "$f" >"$out" \
                          || die "unpack failed: cannot decompress $f (need xz or python3)" ;;
                *.gz) gzip -dc "$f" >"$out" || die "unpack failed: cannot decompress $f" ;;
                *.zst) zstd -qdc "$f" >"$out" || die "unpack failed: cannot decompress $f (need zstd)" ;;
            esac
            echo "$out" >>"$CACHE/modules/order"
        done
        rm -rf "$P/user-mode-linux"   # 180 MB of modules; only the binary and 4 .ko are needed
        printf 'format=%s\nkernel=%s\n%s\n' "$FORMAT" "$kver" "$(printf '%s\n' "${versions[@]}" | grep -v can-utils)" >"$CACHE/uml.ready.tmp"
    fi
    rm -rf "$CACHE/apt" "$P"

    if [[ -f "$CACHE/uml.ready.tmp" ]]; then
        # prepared means: it boots here and vcan0 comes up
        say "test boot of UML (kernel $(sed -n 's/^kernel=//p' "$CACHE/uml.ready.tmp"))"
        mv "$CACHE/uml.ready.tmp" "$CACHE/uml.ready"
        if ! run_uml true; then
            rm -f "$CACHE/uml.ready"
            die "boot failed: the freshly prepared UML did not boot or could not set up vcan0 (see above)"
        fi
    fi
    say "prepared: $(tr '\n' ' ' <"$CACHE/uml.ready"; sed -n 2p "$CACHE/can-utils.ready" 2>/dev/null || echo "can-utils from host")"
}

prepare() {
    mkdir -p "$CACHE" || die "cannot create cache dir $CACHE"
    if ! { uml_ready && can_utils_ready; }; then
        exec 9>"$CACHE/.lock"
        command -v flock >/dev/null && flock 9
        prepare_locked
        exec 9>&-
    fi
}

# --- run ---------------------------------------------------------------------------

pick_tmpdir() {   # a host dir for UML's memory file: tmpfs-ish, writable, exec allowed
    if [[ -n "${AMT_UML_TMPDIR:-}" ]]; then echo "$AMT_UML_TMPDIR"; return; fi
    local d
    for d in /dev/shm /tmp "$CACHE/tmp"; do
        mkdir -p "$d" 2>/dev/null || continue
        [[ -w "$d" ]] || continue
        if command -v findmnt >/dev/null && findmnt -no OPTIONS -T "$d" 2>/dev/null | grep -qw noexec; then continue; fi
        echo "$d"; return
    done
    echo /tmp
}

RUN=""
UML_PID=""
cleanup() {
    [[ -n "$UML_PID" ]] && kill -TERM "$UML_PID" 2>/dev/null || true
    if [[ -n "$RUN" && -d "$RUN" ]]; then
        if [[ "${AMT_UML_KEEP:-0}" == 1 ]]; then say "kept run dir $RUN"; else rm -rf "$RUN"; fi
    fi
}

run_uml() {   # run_uml CMD ARGS...: returns CMD's exit code, 124 timeout, 125 failure
    local bash_bin
    bash_bin=$(command -v bash)
    [[ -n "$RUN" ]] && cleanup          # the previous run of this process (prepare's test boot)
    mkdir -p "$CACHE/runs"
    # run dirs left behind by killed runs (SIGKILL skips the clean-up)
    find "$CACHE/runs" -mindepth 1 -maxdepth 1 -mmin +1440 -exec rm -rf {} + 2>/dev/null || true
    RUN=$(mktemp -d "$CACHE/runs/run.XXXXXX")
    trap cleanup EXIT
    trap 'say "interrupted"; exit 130' INT
    trap 'say "terminated"; exit 143' TERM
    local cu_path=""
    host_has_can_utils || cu_path=":$CACHE/can-utils/usr/bin"

    # The caller's environment, working directory and command, for host bash inside UML.
    {
        echo "# generated by $0"
        local v
        for v in $(compgen -e); do
            case "$v" in PWD|OLDPWD|SHLVL|_|SHELLOPTS|BASHOPTS|PYTEST_CURRENT_TEST|PYTEST_XDIST_*) continue ;; esac
            [[ "$v" == PATH ]] && continue
            printf 'export %s=%q\n' "$v" "${!v}"
        done
        printf 'export PATH=%q\n' "${PATH}${cu_path}"
        printf 'cd %q || { echo "%s: cannot cd to %q inside UML (not on the host filesystem?)" >&2; exit 125; }\n' "$PWD" "$PROG" "$PWD"
        printf 'exec'; printf ' %q' "$@"; printf '\n'
    } >"$RUN/cmd.sh"
    touch "$RUN/stdout" "$RUN/stderr"

    local B="$CACHE/bin/busybox" m
    {
        echo "#!$B sh"
        echo "B=$B; R=$RUN"
        cat <<'EOF'
exec >>$R/setup.log 2>&1 </dev/null
echo booted >$R/booted
off() { $B sync; $B poweroff -f; echo o >/proc/sysrq-trigger; $B sleep 5; }
fail() { echo "$*" >$R/setup-failed; off; }
$B mount -t proc proc /proc || fail "mount -t proc proc /proc"
$B mount -t sysfs sysfs /sys || fail "mount -t sysfs sysfs /sys"
[ -e /dev/null ] || $B mount -t devtmpfs devtmpfs /dev || fail "mount -t devtmpfs devtmpfs /dev"
$B mkdir -p /dev/shm /dev/pts
$B mount -t tmpfs -o mode=1777 tmpfs /dev/shm || fail "mount tmpfs on /dev/shm"
$B mount -t devpts devpts /dev/pts || true
$B mount -t tmpfs -o mode=755 tmpfs /run || fail "mount tmpfs on /run"
EOF
        while read -r m; do echo "\$B insmod $m || fail \"insmod $m\""; done <"$CACHE/modules/order"
        cat <<'EOF'
$B ip link set lo up || fail "ip link set lo up"
$B ip link add dev vcan0 type vcan || fail "ip link add dev vcan0 type vcan"
$B ip link set vcan0 mtu 72 up || fail "ip link set vcan0 mtu 72 up"
[ "$($B cat /sys/class/net/vcan0/mtu)" = 72 ] || fail "vcan0 mtu is not 72 (CAN FD)"
echo ok >$R/setup-ok
EOF
        echo "$bash_bin \$R/cmd.sh </dev/null >>\$R/stdout 2>>\$R/stderr"
        cat <<'EOF'
echo $? >$R/rc.tmp && $B mv $R/rc.tmp $R/rc
off
EOF
    } >"$RUN/init"
    chmod +x "$RUN/init" "$RUN/cmd.sh"

    local tmpdir
    tmpdir=$(pick_tmpdir)
    # `timeout` puts UML and its helper processes into a process group of their own
    # and signals it as a whole (SIGTERM, then SIGKILL 10 s later).
    TMPDIR="$tmpdir" timeout -k 10 "$TIMEOUT" "$CACHE/bin/linux" \
        "mem=$MEM" rootfstype=hostfs rootflags=/ rw "init=$RUN/init" \
        "uml_dir=$RUN/uml" umid=amt con=null ssl=null con0=fd:0,fd:1 \
        </dev/null >"$RUN/boot.log" 2>&1 &
    UML_PID=$!
    # show the command's output as it appears
    tail -n +1 -s 0.2 -f --pid="$UML_PID" "$RUN/stdout" &
    local t1=$!
    tail -n +1 -s 0.2 -f --pid="$UML_PID" "$RUN/stderr" >&2 &
    local t2=$!
    local urc=0
    wait "$UML_PID" || urc=$?
    UML_PID=""
    wait "$t1" "$t2" 2>/dev/null || true

    if [[ -f "$RUN/rc" ]]; then
        local rc
        rc=$(<"$RUN/rc")
        [[ $urc -eq 0 ]] || say "warning: UML did not exit cleanly after the command (status $urc)"
        return "$rc"
    fi
    if [[ $urc -eq 124 || $urc -eq 137 ]]; then
        say "error: timeout: the UML run did not finish within ${TIMEOUT}s (AMT_UML_TIMEOUT); killed"
        [[ -f "$RUN/setup-ok" ]] || { echo "--- UML boot log (tail) ---" >&2; tail -n 20 "$RUN/boot.log" >&2; }
        return 124
    fi
    if [[ -f "$RUN/setup-failed" ]]; then
        say "error: set-up inside UML failed: $(<"$RUN/setup-failed")"
        echo "--- set-up log ---" >&2; cat "$RUN/setup.log" >&2
        echo "--- UML boot log (tail) ---" >&2; tail -n 20 "$RUN/boot.log" >&2
        return 125
    fi
    echo "--- UML boot log (tail) ---" >&2
    tail -n 30 "$RUN/boot.log" >&2
    if [[ ! -f "$RUN/booted" ]]; then
        say "error: boot failed: UML exited with status $urc before running its init script (memory file dir TMPDIR=$tmpdir; try AMT_UML_TMPDIR=/tmp or AMT_UML_MEM=512M)"
    else
        say "error: boot failed: UML exited with status $urc without reporting the command's exit code"
    fi
    return 125
}

# --- main --------------------------------------------------------------------------

[[ $# -ge 1 ]] || usage
cmd=$1; shift
case "$cmd" in
    prepare)
        [[ $# -eq 0 ]] || usage
        prepare
        echo "$CACHE"
        ;;
    run)
        [[ "${1:-}" == "--" ]] && shift
        [[ $# -ge 1 ]] || usage
        prepare
        rc=0
        run_uml "$@" || rc=$?
        exit "$rc"
        ;;
    -h|--help|help) usage ;;
    *) usage ;;
esac
