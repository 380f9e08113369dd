#!/usr/bin/env bash
# Install vsd on a cell PC (Debian 12, as root), from a checkout of this repository:
# the program in a virtual environment under /opt/vsd, the service, the udev rules for
# the serial adapters, the kernel network settings, and a cell file to start from (an
# existing /etc/vsd/cell.yaml is never overwritten). docs/cell-pc-setup.md walks through
# it and what comes after.
#
#   etc/install.sh [--root DIR] [--no-venv] [--cell FILE]
#
# --root DIR   install into DIR instead of / (a scratch root: nothing is activated)
# --no-venv    leave /opt/vsd alone (the program is installed already)
# --cell FILE  the cell file to start from (default etc/cell-example.yaml)
set -euo pipefail

usage() {
    cat <<'EOF_USAGE'
usage: etc/install.sh [--root DIR] [--no-venv] [--cell FILE]

Install vsd on a cell PC (Debian 12, as root) from this checkout: the program in a
virtual environment under /opt/vsd, the systemd unit, the udev rules for the serial
adapters, the sysctl settings, the documents, and /etc/vsd/cell.yaml to start from (an
existing one is never overwritten). docs/cell-pc-setup.md walks through it.

  --root DIR   install into DIR instead of / (a scratch root: nothing is activated)
  --no-venv    leave /opt/vsd alone (the program is installed already)
  --cell FILE  the cell file to start from (default etc/cell-example.yaml)
  -h, --help   this text
EOF_USAGE
}

src="$(cd "$(dirname "$0")/.." && pwd)"
root=/
venv=yes
cell="$src/etc/cell-example.yaml"
while [ $# -gt 0 ]; do
    case "$1" in
        --root) root="${2:?--root needs a directory}"; shift 2 ;;
        --no-venv) venv=no; shift ;;
        --cell) cell="${2:?--cell needs a file}"; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "install.sh: unknown option $1 (etc/install.sh --help)" >&2; exit 2 ;;
    esac
done
[ -f "$cell" ] || { echo "install.sh: no cell file $cell" >&2; exit 2; }
root="${root%/}"
live=no
[ -z "$root" ] && live=yes
if [ "$live" = yes ] && [ "$(id -u)" -ne 0 ]; then
    echo "install.sh: run as root (or give --root DIR for a scratch root)" >&2
    exit 2
fi

put() {  # put MODE SOURCE TARGET: install one file, say where it went
    install -D -m "$1" "$2" "$root$3"
    echo "  $3"
}

echo "installing vsd into ${root:-/}"
if [ "$venv" = yes ]; then
    python3 -m venv "$root/opt/vsd"
    "$root/opt/vsd/bin/pip" install --quiet --upgrade pip
    "$root/opt/vsd/bin/pip" install --quiet "$src"
    echo "  /opt/vsd (vsd $("$root/opt/vsd/bin/vsd" --version | cut -d' ' -f2))"
fi
put 0644 "$src/systemd/vsd.service" /etc/systemd/system/vsd.service
put 0644 "$src/etc/udev/99-vsd-serial.rules" /etc/udev/rules.d/99-vsd-serial.rules
put 0644 "$src/etc/sysctl.d/60-vsd.conf" /etc/sysctl.d/60-vsd.conf
for doc in README.md docs/cell-pc-setup.md etc/network/20-vsd-camera.network \
    etc/network/20-vsd-robot.network etc/grafana-dashboard.json systemd/vsd-realtime.conf; do
    put 0644 "$src/$doc" "/usr/share/doc/vsd/$(basename "$doc")"
done
# the users' documents, where README.md's links expect them
for doc in "$src"/docs/architecture.md "$src"/docs/trace-csv.md "$src"/docs/cli-json.md \
    "$src"/docs/protocols/*.md; do
    put 0644 "$doc" "/usr/share/doc/vsd/${doc#"$src"/}"
done
if [ -e "$root/etc/vsd/cell.yaml" ]; then
    echo "  /etc/vsd/cell.yaml (kept: it exists)"
else
    put 0640 "$cell" /etc/vsd/cell.yaml
fi

if [ "$live" = no ]; then
    echo "scratch root: no group created, nothing reloaded or started"
    exit 0
fi
getent group vsd >/dev/null || groupadd --system vsd   # operators of vsd ctl join it
getent group dialout >/dev/null || groupadd --system dialout
sysctl --quiet --system
if command -v udevadm >/dev/null; then
    udevadm control --reload && udevadm trigger --subsystem-match=tty
fi
systemctl daemon-reload
cat <<NEXT
next:
  edit /etc/vsd/cell.yaml, then  /opt/vsd/bin/vsd check-config /etc/vsd/cell.yaml
  /opt/vsd/bin/vsd link-test /etc/vsd/cell.yaml     (with the robot program at RSI_ON)
  /opt/vsd/bin/vsd sensor-test /etc/vsd/cell.yaml
  systemctl enable --now vsd && systemctl status vsd
  usermod -aG vsd <operator>                         (who may use vsd ctl)
NEXT
