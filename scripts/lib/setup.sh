# Set-up of the outside tools the tests use; sourced by scripts/test.
#
# Installs, each with its own package manager, only what is missing, and says
# in one line what it found:
#   * Debian's `prometheus` package: prometheus and promtool;
#   * Debian's `systemd` package when systemd-analyze is missing (harmless in
#     a container: it brings the tools, it does not become init), and strace;
#   * a Python virtualenv in $CYCLOMON_CACHE/venv with eclipse-zenoh and
#     hdf5storage (MATLAB v7.3 files written through libhdf5);
#   * zenohd with `cargo install zenohd --locked`, into
#     $CYCLOMON_CACHE/zenohd, the same minor version as the zenoh crate in
#     Cargo.lock (about 7.5 min cold on 2 cores; skipped once installed);
#   * cargo-fuzz with `cargo install --locked`, into $CYCLOMON_CACHE/cargo-fuzz
#     (about 1.5 min cold; skipped once installed), put on PATH for scripts/fuzz.
# and exports their paths for the tests:
#   CYCLOMON_TEST_PYTHON, CYCLOMON_TEST_ZENOHD, CYCLOMON_TEST_PROMETHEUS,
#   CYCLOMON_TEST_PROMTOOL, CYCLOMON_TEST_SYSTEMD_ANALYZE (empty if absent).
# A variable already set to an executable is used as it is.
#
# Works as root with no terminal (CI=true); as another user it uses sudo -n
# for apt-get when it can, and otherwise says what to install.

CYCLOMON_CACHE="${CYCLOMON_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/cyclomon}"
export CYCLOMON_CACHE

# The zenoh minor version the project builds against (1.10 until Cargo.lock
# says otherwise): zenohd and the Python package must speak the same protocol.
zenoh_minor() {
    local v
    v="$(awk '/^name = "zenoh"$/ { getline; gsub(/version = |"/, ""); print; exit }' Cargo.lock 2>/dev/null || true)"
    if [[ "$v" =~ ^([0-9]+)\.([0-9]+)\. ]]; then
        echo "${BASH_REMATCH[1]}.${BASH_REMATCH[2]}"
    else
        echo "1.10"
    fi
}

_apt_updated=""
apt_install() {
    # apt_install PACKAGE...: install Debian packages, `apt-get update` once per run.
    local sudo=""
    if [[ "$(id -u)" != 0 ]]; then
        if command -v sudo >/dev/null && sudo -n true 2>/dev/null; then
            sudo="sudo -n"
        else
            echo "setup: need root to install Debian packages: $*" >&2
            echo "setup: run as root, or install them yourself: apt-get install $*" >&2
            return 1
        fi
    fi
    if ! command -v apt-get >/dev/null; then
        echo "setup: no apt-get here; install these packages by hand: $*" >&2
        return 1
    fi
    local log="$CYCLOMON_CACHE/apt.log"
    mkdir -p "$CYCLOMON_CACHE"
    if [[ -z "$_apt_updated" ]]; then
        if ! $sudo env DEBIAN_FRONTEND=noninteractive apt-get update -q >"$log" 2>&1; then
            cat "$log" >&2
            return 1
        fi
        _apt_updated=1
    fi
    # A server package (prometheus) starts its daemon from its maintainer
    # script, listening on every interface. The tests start their own, on
    # loopback, and stop them: forbid service starts while installing, the
    # way Debian's container images do, unless a policy is already in place.
    local policy="/usr/sbin/policy-rc.d" own_policy=""
    if [[ ! -e "$policy" ]]; then
        printf '#!/bin/sh\n# cyclomon scripts/test: no service starts during its installs\nexit 101\n' |
            $sudo tee "$policy" >/dev/null
        $sudo chmod 0755 "$policy"
        own_policy=1
    fi
    local rc=0
    $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "$@" >>"$log" 2>&1 || rc=$?
    if [[ -n "$own_policy" ]]; then
        $sudo rm -f "$policy"
    fi
    if ((rc != 0)); then
        tail -n 40 "$log" >&2
        return 1
    fi
}

setup_prometheus() {
    if [[ -x "${CYCLOMON_TEST_PROMTOOL:-}" && -x "${CYCLOMON_TEST_PROMETHEUS:-}" ]]; then
        :
    elif command -v promtool >/dev/null && command -v prometheus >/dev/null; then
        CYCLOMON_TEST_PROMTOOL="$(command -v promtool)"
        CYCLOMON_TEST_PROMETHEUS="$(command -v prometheus)"
    else
        echo "setup: installing Debian's prometheus package"
        apt_install prometheus
        CYCLOMON_TEST_PROMTOOL="$(command -v promtool)"
        CYCLOMON_TEST_PROMETHEUS="$(command -v prometheus)"
    fi
    export CYCLOMON_TEST_PROMTOOL CYCLOMON_TEST_PROMETHEUS
    echo "setup: prometheus $("$CYCLOMON_TEST_PROMETHEUS" --version 2>&1 | awk 'NR==1 {print $3}'), promtool: $CYCLOMON_TEST_PROMTOOL"
}

setup_strace() {
    # For the sandbox check of the systemd units (scripts/deploy/sandbox_check.py).
    if ! command -v strace >/dev/null; then
        echo "setup: installing Debian's strace package"
        apt_install strace || echo "setup: NOTE no strace: the sandbox check will be skipped"
    fi
}

setup_systemd_analyze() {
    CYCLOMON_TEST_SYSTEMD_ANALYZE="${CYCLOMON_TEST_SYSTEMD_ANALYZE:-$(command -v systemd-analyze || true)}"
    if [[ -z "$CYCLOMON_TEST_SYSTEMD_ANALYZE" ]]; then
        # Debian's systemd package in a container only brings the tools (it
        # does not take over PID 1); a host that booted systemd has it already.
        echo "setup: installing Debian's systemd package for systemd-analyze"
        if apt_install systemd; then
            CYCLOMON_TEST_SYSTEMD_ANALYZE="$(command -v systemd-analyze || true)"
        fi
    fi
    export CYCLOMON_TEST_SYSTEMD_ANALYZE
    if [[ -n "$CYCLOMON_TEST_SYSTEMD_ANALYZE" ]]; then
        echo "setup: $("$CYCLOMON_TEST_SYSTEMD_ANALYZE" --version | head -n 1)"
    else
        echo "setup: NOTE no systemd-analyze: the unit file check will be skipped"
    fi
}

setup_python() {
    local minor="$1" venv="$CYCLOMON_CACHE/venv"
    if [[ -x "${CYCLOMON_TEST_PYTHON:-}" ]]; then
        export CYCLOMON_TEST_PYTHON
        echo "setup: python (given): $CYCLOMON_TEST_PYTHON"
        return
    fi
    local have=""
    if [[ -x "$venv/bin/python" ]]; then
        have="$("$venv/bin/python" -c 'import importlib.metadata as m; print(m.version("eclipse-zenoh"))' 2>/dev/null || true)"
    fi
    if [[ "$have" != "$minor".* ]]; then
        echo "setup: creating $venv with eclipse-zenoh ~=$minor.0"
        if ! command -v python3 >/dev/null; then
            apt_install python3 python3-venv
        fi
        if ! python3 -m venv --clear "$venv" >/dev/null 2>&1; then
            # Debian splits venv (and ensurepip) out of python3.
            apt_install python3-venv
            python3 -m venv --clear "$venv"
        fi
        "$venv/bin/python" -m pip install -q --disable-pip-version-check --no-input "eclipse-zenoh~=$minor.0"
        have="$("$venv/bin/python" -c 'import importlib.metadata as m; print(m.version("eclipse-zenoh"))')"
    fi
    # hdf5storage (with h5py and numpy) writes MATLAB v7.3 files through libhdf5: the
    # outside writer the MAT-file reader is tested against (tests/cli_readers.rs).
    if ! "$venv/bin/python" -c 'import hdf5storage' >/dev/null 2>&1; then
        echo "setup: installing hdf5storage into $venv"
        "$venv/bin/python" -m pip install -q --disable-pip-version-check --no-input "hdf5storage~=0.2"
    fi
    CYCLOMON_TEST_PYTHON="$venv/bin/python"
    export CYCLOMON_TEST_PYTHON
    echo "setup: python eclipse-zenoh $have: $CYCLOMON_TEST_PYTHON"
}

# zenohd_version PATH: prints e.g. 1.10.2, or nothing.
zenohd_version() {
    "$1" --version 2>/dev/null | grep -oE '[0-9]+\.[0-9]+\.[0-9]+' | head -n 1 || true
}

setup_zenohd() {
    local minor="$1" root="$CYCLOMON_CACHE/zenohd" candidate v
    for candidate in "${CYCLOMON_TEST_ZENOHD:-}" "$root/bin/zenohd" "$(command -v zenohd || true)"; do
        [[ -n "$candidate" && -x "$candidate" ]] || continue
        v="$(zenohd_version "$candidate")"
        if [[ "$v" == "$minor".* ]]; then
            CYCLOMON_TEST_ZENOHD="$candidate"
            export CYCLOMON_TEST_ZENOHD
            echo "setup: zenohd $v: $candidate"
            return
        fi
    done
    local log="$CYCLOMON_CACHE/zenohd-install.log"
    mkdir -p "$CYCLOMON_CACHE"
    echo "setup: installing zenohd ~$minor with cargo into $root (about 7.5 min cold on 2 cores; log $log)"
    # A temporary target directory, removed after the install: the project's
    # CARGO_TARGET_DIR keeps only the project's own build.
    if ! env -u CARGO_TARGET_DIR cargo install --locked --quiet --root "$root" \
        --version "~$minor" zenohd >"$log" 2>&1; then
        tail -n 40 "$log" >&2
        return 1
    fi
    CYCLOMON_TEST_ZENOHD="$root/bin/zenohd"
    export CYCLOMON_TEST_ZENOHD
    echo "setup: zenohd $(zenohd_version "$CYCLOMON_TEST_ZENOHD"): $CYCLOMON_TEST_ZENOHD"
}

setup_cargo_fuzz() {
    # cargo-fuzz for scripts/fuzz: libFuzzer targets on the stable toolchain
    # (--sanitizer none). Into $CYCLOMON_CACHE/cargo-fuzz, skipped when present.
    local root="$CYCLOMON_CACHE/cargo-fuzz" log="$CYCLOMON_CACHE/cargo-fuzz-install.log"
    if [[ ! -x "$root/bin/cargo-fuzz" ]]; then
        mkdir -p "$CYCLOMON_CACHE"
        echo "setup: installing cargo-fuzz with cargo into $root (about 1.5 min cold; log $log)"
        if ! env -u CARGO_TARGET_DIR cargo install --locked --quiet --root "$root" \
            --version "~0.13" cargo-fuzz >"$log" 2>&1; then
            tail -n 40 "$log" >&2
            return 1
        fi
    fi
    export PATH="$root/bin:$PATH"
    echo "setup: $(cargo-fuzz --version): $root/bin/cargo-fuzz"
}
