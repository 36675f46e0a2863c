#!/usr/bin/env bash
# .ci/trixie.sh -- DOLFINx 0.9 (Debian 13 "trixie") CI leg.
#
# Usage (as root):
#   .ci/trixie.sh [SOURCE_TREE]        # SOURCE_TREE defaults to the repository root
#
# 1. builds (once) a Debian 13 root with debootstrap in $HYBRID_TRIXIE_ROOT
#    (default /var/cache/hybrid-ci/trixie) and installs the Debian packages the
#    project needs; a stamp file records the package list, so later runs reuse
#    the root and only install packages added to the list;
# 2. copies SOURCE_TREE to /opt/project inside the root;
# 3. mounts /proc, /sys, /dev, /dev/pts, /dev/shm inside, runs the test command
#    in the chroot and unmounts everything again (trap: also on failure/^C).
# Exit status = the test command's exit status (or non-zero on setup failure).
#
# Environment:
#   HYBRID_TRIXIE_ROOT      chroot directory     (default /var/cache/hybrid-ci/trixie)
#   HYBRID_TRIXIE_TEST_CMD  command run by bash inside the chroot, in /opt/project
#                           (default: /opt/venv/bin/python -m pytest -q --durations=25 tests, the host leg's suite)
#   HYBRID_TRIXIE_MIRROR    Debian archive URI   (default: the URI of the host's apt source
#                           for its own release, /etc/apt/sources.list and
#                           /etc/apt/sources.list.d/*.list / *.sources; none found: error)
#   HYBRID_TRIXIE_SECURITY_MIRROR  security archive URI (default: the host's apt source
#                           for <release>-security; none found: no security line)
#   HYBRID_TRIXIE_EXTRA_PACKAGES  additional Debian packages (space separated)
#   HYBRID_TRIXIE_REBUILD=1 delete the cached root and build it from scratch
# See .ci/README-trixie.md for timings and the DOLFINx 0.5 / 0.9 API table.
set -euo pipefail

SUITE=trixie
STAMP_VERSION=1
log()  { printf '[trixie] %s\n' "$*" >&2; }
die()  { printf '[trixie] ERROR: %s\n' "$*" >&2; exit 2; }
now()  { date +%s; }

SCRIPT_DIR=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
DEFAULT_SRC=$(cd "$SCRIPT_DIR/.." && pwd)
SRC=${1:-$DEFAULT_SRC}
[[ -d $SRC ]] || die "source tree '$SRC' is not a directory"
SRC=$(cd "$SRC" && pwd)

ROOT=${HYBRID_TRIXIE_ROOT:-/var/cache/hybrid-ci/trixie}
ROOT=${ROOT%/}
[[ -n $ROOT && $ROOT != / ]] || die "HYBRID_TRIXIE_ROOT must not be /"
case "$ROOT/" in "$SRC"/*) die "HYBRID_TRIXIE_ROOT ($ROOT) must be outside the source tree ($SRC)";; esac
TEST_CMD=${HYBRID_TRIXIE_TEST_CMD:-'/opt/venv/bin/python -m pytest -q --durations=25 tests'}
# into /opt/venv of the root (.ci/pypi.sh), numpy/h5py/vtk Debian's; pyvista 0.44: VTK 9.0 to 9.3 (trixie 9.3)
PYPI_PACKAGES=(SurfaceTopography pyvista==0.44.2)
PROJECT_DIR=/opt/project

PACKAGES=(python3-dolfinx-real python3-gmsh python3-numba python3-mpi4py python3-pytest
          python3-matplotlib python3-scipy python3-meshio python3-venv openmpi-bin
          python3-nbclient python3-nbformat python3-ipykernel python3-h5py python3-h5py-mpi
          python3-vtk9 xvfb lammps ca-certificates)
# shellcheck disable=SC2206
[[ -n ${HYBRID_TRIXIE_EXTRA_PACKAGES:-} ]] && PACKAGES+=(${HYBRID_TRIXIE_EXTRA_PACKAGES})
mapfile -t PACKAGES < <(printf '%s\n' "${PACKAGES[@]}" | sort -u)

[[ $(id -u) -eq 0 ]] || die "must run as root (debootstrap, mount and chroot need it)"
for t in chroot mount umount mountpoint flock tar; do
    command -v "$t" >/dev/null || die "'$t' not found on the host"
done

# --- Debian mirror: the host's own apt configuration, never a built-in host ---
# apt_sources: one "URI<TAB>suite" line per enabled deb source of the host, from the
# one-line format (*.list) and the deb822 format (*.sources).
apt_sources() {
    local f
    for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
        [[ -r $f ]] || continue
        awk '{ sub(/#.*/, "") } $1 == "deb" {
                 i = 2; if ($i ~ /^\[/) { while ($i !~ /\]$/ && i < NF) i++; i++ }
                 if (i + 1 <= NF) print $i "\t" $(i + 1) }' "$f"
    done
    for f in /etc/apt/sources.list.d/*.sources; do
        [[ -r $f ]] || continue
        awk 'function flush(   i, j, nu, ns, us, ss) {
                 if (types ~ /(^| )deb( |$)/ && enabled != "no") {
                     nu = split(uris, us, " "); ns = split(suites, ss, " ")
                     for (i = 1; i <= nu; i++) for (j = 1; j <= ns; j++) print us[i] "\t" ss[j]
                 }
                 types = uris = suites = ""; enabled = "yes"
             }
             BEGIN { enabled = "yes" }
             /^[[:space:]]*#/ { next }
             /^[[:space:]]*$/ { flush(); next }
             { key = tolower($1); sub(/:$/, "", key); $1 = ""; sub(/^ +/, "")
               if (key == "types") types = $0; else if (key == "uris") uris = $0
               else if (key == "suites") suites = $0; else if (key == "enabled") enabled = tolower($0) }
             END { flush() }' "$f"
    done
}
host_release() { ( . /etc/os-release 2>/dev/null; echo "${VERSION_CODENAME:-}" ); }
# first_uri SUITE: URI of the first host source that serves SUITE
first_uri() { apt_sources | awk -F'\t' -v s="$1" '$2 == s { sub(/\/+$/, "", $1); print $1; exit }'; }
if [[ -z ${HYBRID_TRIXIE_MIRROR:-} ]]; then
    release=$(host_release)
    [[ -n $release ]] || die "cannot read the host release (VERSION_CODENAME in /etc/os-release); set HYBRID_TRIXIE_MIRROR"
    MIRROR=$(first_uri "$release")
    [[ -n $MIRROR ]] || die "no apt source for the host release '$release' in /etc/apt/sources.list, /etc/apt/sources.list.d/*.list or *.sources; set HYBRID_TRIXIE_MIRROR to a Debian archive URI"
    SECURITY_MIRROR=${HYBRID_TRIXIE_SECURITY_MIRROR:-$(first_uri "$release-security")}
else
    MIRROR=${HYBRID_TRIXIE_MIRROR%/}
    SECURITY_MIRROR=${HYBRID_TRIXIE_SECURITY_MIRROR:-}
fi
SECURITY_MIRROR=${SECURITY_MIRROR%/}

# --- mounts and cleanup -----------------------------------------------------
MOUNTS=()          # mount points we mounted, in mount order
do_mount() {       # do_mount TARGET mount-args...
    local target=$1; shift
    mkdir -p "$target"
    if mountpoint -q "$target"; then
        die "$target is already a mount point (another run active, or a stale mount: umount it)"
    fi
    mount "$@" "$target"
    MOUNTS+=("$target")
}
mount_chroot() {
    stop_chroot_procs; clear_stale_mounts
    do_mount "$ROOT/proc"    -t proc proc
    do_mount "$ROOT/sys"     -t sysfs sysfs
    do_mount "$ROOT/dev"     --bind /dev
    do_mount "$ROOT/dev/pts" --bind /dev/pts
    do_mount "$ROOT/dev/shm" -t tmpfs -o mode=1777,nosuid,nodev tmpfs   # private shm for MPI
}
umount_chroot() {
    local i m
    for (( i=${#MOUNTS[@]}-1; i>=0; i-- )); do
        m=${MOUNTS[i]}
        if mountpoint -q "$m"; then
            umount "$m" 2>/dev/null || { log "umount $m busy, detaching lazily"; umount -l "$m" || true; }
        fi
    done
    MOUNTS=()
}
# Refuse to delete anything while something is mounted below $ROOT.
assert_no_mounts() {
    if grep -qF " $ROOT/" /proc/self/mounts; then
        die "mounts below $ROOT are still active: $(grep -F " $ROOT/" /proc/self/mounts | cut -d' ' -f2 | tr '\n' ' ')"
    fi
}
cleanup() {
    local rc=$?
    trap - EXIT INT TERM HUP
    stop_chroot_procs
    umount_chroot
    if grep -qF " $ROOT/" /proc/self/mounts; then
        log "WARNING: still mounted below $ROOT:"; grep -F " $ROOT/" /proc/self/mounts >&2 || true
    fi
    exit "$rc"
}
trap cleanup EXIT
trap 'log "interrupted"; exit 130' INT
trap 'log "terminated"; exit 143' TERM HUP

# one run at a time per root
mkdir -p "$(dirname "$ROOT")"
exec 9>"$ROOT.lock"
flock -n 9 || { log "waiting for another run holding $ROOT.lock"; flock 9; }
# Holding the lock, no other run is active: mounts still below $ROOT were left by a
# run that was killed before its trap ran (SIGKILL, a session ending); drop them.
clear_stale_mounts() {
    local m stale
    mapfile -t stale < <(awk -v r="$ROOT/" 'index($2, r) == 1 { print $2 }' /proc/self/mounts | sort -r)
    (( ${#stale[@]} )) || return 0
    log "removing ${#stale[@]} stale mount(s) left by a killed run: ${stale[*]}"
    for m in "${stale[@]}"; do
        umount "$m" 2>/dev/null || umount -l "$m" || die "cannot unmount the stale mount $m"
    done
}

BOOTSTRAP_MARK=$ROOT/.hybrid-ci-debootstrap-done
STAMP=$ROOT/.hybrid-ci-stamp
T_DEBOOTSTRAP="cached"; T_INSTALL="cached"; T_COPY=0; T_TEST=0

CHROOT_ENV=(HOME=/root LANG=C.UTF-8 LC_ALL=C.UTF-8 TERM="${TERM:-dumb}"
    PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
    DEBIAN_FRONTEND=noninteractive
    OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
    OMPI_MCA_btl=self,sm                       # no TCP-interface probing on one host
    OMPI_MCA_rmaps_base_oversubscribe=1 PRTE_MCA_rmaps_default_mapping_policy=:oversubscribe
    PYTHONPATH=$PROJECT_DIR PYTHONDONTWRITEBYTECODE=1)
# the host's pip configuration (index, certificates) for the venv phase: PIP_* variables and pip.conf
while IFS='=' read -r name value; do
    [[ $name == PIP_* ]] && CHROOT_ENV+=("$name=$value")
done < <(env)
chroot_run() {     # run a command in the chroot with a clean environment
    chroot "$ROOT" /usr/bin/env -i "${CHROOT_ENV[@]}" "$@"
}
TEST_PID=
# Stop whatever still runs inside the root (test process group first, then any
# process whose root directory is $ROOT, e.g. orphaned MPI ranks).
stop_chroot_procs() {
    local p pids=() n
    if [[ -n $TEST_PID ]] && kill -0 "$TEST_PID" 2>/dev/null; then
        log "stopping test process group $TEST_PID"
        kill -TERM -- "-$TEST_PID" 2>/dev/null || true
        for n in 1 2 3 4 5 6 7 8 9 10; do kill -0 "$TEST_PID" 2>/dev/null || break; sleep 0.5; done
        kill -KILL -- "-$TEST_PID" 2>/dev/null || true
    fi
    for p in /proc/[0-9]*; do
        [[ $(readlink "$p/root" 2>/dev/null) == "$ROOT" ]] && pids+=("${p#/proc/}")
    done
    if (( ${#pids[@]} )); then
        log "killing ${#pids[@]} leftover process(es) inside $ROOT: ${pids[*]}"
        kill -KILL "${pids[@]}" 2>/dev/null || true
        sleep 0.5
    fi
}

# --- phase 1: debootstrap ----------------------------------------------------
if [[ ${HYBRID_TRIXIE_REBUILD:-0} == 1 && -e $ROOT ]]; then
    log "HYBRID_TRIXIE_REBUILD=1: removing $ROOT"
    assert_no_mounts; rm -rf --one-file-system "$ROOT"
fi
if [[ ! -e $BOOTSTRAP_MARK ]]; then
    if ! command -v debootstrap >/dev/null; then
        log "installing debootstrap on the host"
        apt-get install -y debootstrap >/dev/null
    fi
    if [[ -e $ROOT ]]; then
        log "removing incomplete root $ROOT"
        assert_no_mounts; rm -rf --one-file-system "$ROOT"
    fi
    log "debootstrap $SUITE from $MIRROR into $ROOT"
    t0=$(now)
    debootstrap --variant=minbase --components=main "$SUITE" "$ROOT" "$MIRROR" \
        > "$ROOT.debootstrap.log" 2>&1 \
        || { tail -n 30 "$ROOT.debootstrap.log" >&2; die "debootstrap failed (log: $ROOT.debootstrap.log)"; }
    {
        echo "deb $MIRROR $SUITE main"
        echo "deb $MIRROR $SUITE-updates main"
        if [[ -n $SECURITY_MIRROR ]]; then
            echo "deb $SECURITY_MIRROR $SUITE-security main"
        else
            log "no security archive in the host's apt sources: $SUITE-security not configured"
        fi
    } > "$ROOT/etc/apt/sources.list"
    printf '#!/bin/sh\nexit 101\n' > "$ROOT/usr/sbin/policy-rc.d"; chmod 755 "$ROOT/usr/sbin/policy-rc.d"
    echo 'APT::Install-Recommends "false";' > "$ROOT/etc/apt/apt.conf.d/90hybrid-ci"
    rm -f "$STAMP"
    date -u +%FT%TZ > "$BOOTSTRAP_MARK"
    T_DEBOOTSTRAP=$(( $(now) - t0 ))
    log "debootstrap done in ${T_DEBOOTSTRAP} s"
else
    log "reusing debootstrapped root $ROOT (since $(cat "$BOOTSTRAP_MARK"))"
fi
cp -L /etc/resolv.conf "$ROOT/etc/resolv.conf" 2>/dev/null || true

# --- phase 2: packages -------------------------------------------------------
want_stamp() {
    printf 'stamp-version %s\nsuite %s\nmirror %s\n' "$STAMP_VERSION" "$SUITE" "$MIRROR"
    printf 'package %s\n' "${PACKAGES[@]}"
}
mount_chroot
missing=()
for p in "${PACKAGES[@]}"; do
    st=$(chroot_run dpkg-query -W -f='${db:Status-Status}' "$p" 2>/dev/null || true)
    [[ $st == installed ]] || missing+=("$p")
done
if [[ ! -e $STAMP ]] || ! cmp -s "$STAMP" <(want_stamp) || (( ${#missing[@]} )); then
    if (( ${#missing[@]} )); then
        log "installing ${#missing[@]} package(s): ${missing[*]}"
    else
        log "package list/stamp changed, re-checking packages"
    fi
    t0=$(now)
    rm -f "$STAMP"
    chroot_run apt-get -q update > "$ROOT.apt.log" 2>&1 \
        || { tail -n 30 "$ROOT.apt.log" >&2; die "apt-get update failed (log: $ROOT.apt.log)"; }
    chroot_run apt-get -q -y install "${PACKAGES[@]}" >> "$ROOT.apt.log" 2>&1 \
        || { tail -n 30 "$ROOT.apt.log" >&2; die "apt-get install failed (log: $ROOT.apt.log)"; }
    chroot_run apt-get clean
    chroot_run python3 -c "import dolfinx, gmsh, numba, mpi4py" \
        || die "import check failed inside $ROOT"
    want_stamp > "$STAMP"
    T_INSTALL=$(( $(now) - t0 ))
    log "package install done in ${T_INSTALL} s"
else
    log "all ${#PACKAGES[@]} packages present (stamp $STAMP matches)"
fi
chroot_run python3 - <<'EOF' >&2 || true
import sys, numpy, numba, dolfinx, mpi4py
print(f"[trixie] python {sys.version.split()[0]}, dolfinx {dolfinx.__version__}, "
      f"numba {numba.__version__}, numpy {numpy.__version__}, mpi4py {mpi4py.__version__}")
EOF

# --- phase 3: copy the project ---------------------------------------------
t0=$(now)
dest=$ROOT$PROJECT_DIR
if [[ -e $dest ]]; then rm -rf --one-file-system "$dest"; fi
mkdir -p "$dest"
if git -C "$SRC" rev-parse --is-inside-work-tree >/dev/null 2>&1 \
   && [[ $(git -C "$SRC" rev-parse --show-toplevel) == "$SRC" ]]; then
    # tracked + untracked-but-not-ignored files of the working tree (like git archive,
    # but with uncommitted changes); files deleted in the work tree are skipped
    (cd "$SRC" && git ls-files -z --cached --others --exclude-standard \
        | while IFS= read -r -d '' f; do [[ -e $f || -L $f ]] && printf '%s\0' "$f"; done \
        | tar --null -T - -cf -) | tar -C "$dest" -xf -
    how="git ls-files"
else
    tar -C "$SRC" --exclude=.git --exclude=__pycache__ --exclude='*.pyc' \
        --exclude=.pytest_cache -cf - . | tar -C "$dest" -xf -
    how="tar"
fi
T_COPY=$(( $(now) - t0 ))
log "copied $SRC -> $PROJECT_DIR ($how, $(find "$dest" -type f | wc -l) files, ${T_COPY} s)"

# --- phase 3b: PyPI packages in /opt/venv of the root (host pip configuration) ----------
if ! chroot_run /opt/venv/bin/python -c "import dolfinx, SurfaceTopography.Generation, vtkmodules, pyvista" 2>/dev/null; then
    t0=$(now)
    [[ -f /etc/pip.conf ]] && cp /etc/pip.conf "$ROOT/etc/pip.conf"
    # the host's CA bundle (its package index may sit behind a certificate Debian's bundle lacks)
    host_ca=${PIP_CERT:-$(python3 -m pip config get global.cert 2>/dev/null || true)}
    host_ca=${host_ca:-/etc/ssl/certs/ca-certificates.crt}
    if [[ -f $host_ca ]]; then
        mkdir -p "$ROOT/etc/hybrid-ci" && cp "$host_ca" "$ROOT/etc/hybrid-ci/host-ca.crt"
        CHROOT_ENV+=(PIP_CERT=/etc/hybrid-ci/host-ca.crt)
    fi
    chroot_run python3 -m venv --system-site-packages /opt/venv \
        || die "python3 -m venv failed inside $ROOT"
    chroot_run "$PROJECT_DIR/.ci/pypi.sh" /opt/venv/bin/python /usr/bin/python3 "${PYPI_PACKAGES[@]}" \
        || die "PyPI packages ${PYPI_PACKAGES[*]} could not be installed inside $ROOT (pip configuration of the host: $(pip config list 2>/dev/null | tr '\n' ' '))"
    log "PyPI packages ${PYPI_PACKAGES[*]} installed into /opt/venv in $(( $(now) - t0 )) s"
else
    log "PyPI packages present in /opt/venv"
fi

# --- phase 4: tests ----------------------------------------------------------
log "running in chroot: $TEST_CMD"
t0=$(now)
# own session/process group, in the background, so that a signal to this script
# is handled at once (trap) and the whole test process tree can be stopped
setsid chroot "$ROOT" /usr/bin/env -i "${CHROOT_ENV[@]}" \
    /bin/bash -c "cd $PROJECT_DIR && $TEST_CMD" < /dev/null &
TEST_PID=$!
rc=0
wait "$TEST_PID" || rc=$?
TEST_PID=
T_TEST=$(( $(now) - t0 ))
stop_chroot_procs
umount_chroot
fmt() { [[ $1 == cached ]] && echo cached || echo "$1 s"; }
log "timings: debootstrap $(fmt "$T_DEBOOTSTRAP"), package install $(fmt "$T_INSTALL"), copy ${T_COPY} s, tests ${T_TEST} s"
log "test command exit status: $rc"
exit "$rc"
