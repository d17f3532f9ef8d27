#!/usr/bin/env bash
# Install cellctl as a systemd service on a cell PC (run as root from a clone):
#   /opt/cellctl/src      a copy of this repository
#   /opt/cellctl/venv     its virtual environment
#   /etc/cellctl          cell.yaml (from config/cell.example.yaml), cellctl.env (secrets)
#   /var/lib/cellctl      records (cellctl.sqlite3) and fault flight recorders
# An existing /etc/cellctl/cell.yaml or cellctl.env is never overwritten.
# PREFIX=/some/root ./deploy/install.sh installs under that root without touching systemd
# (to try it out).
set -euo pipefail

PREFIX="${PREFIX:-}"
SRC="$(cd "$(dirname "$0")/.." && pwd)"
OPT="$PREFIX/opt/cellctl"
ETC="$PREFIX/etc/cellctl"
VAR="$PREFIX/var/lib/cellctl"
UNIT_DIR="$PREFIX/etc/systemd/system"
PYTHON="${PYTHON:-python3}"

if [[ -z "$PREFIX" && $EUID -ne 0 ]]; then
  echo "install.sh: run as root (or set PREFIX to try it out)" >&2
  exit 1
fi

if [[ -z "$PREFIX" ]] && ! id cellctl >/dev/null 2>&1; then
  useradd --system --home-dir /var/lib/cellctl --shell /usr/sbin/nologin cellctl
fi

mkdir -p "$OPT" "$ETC" "$VAR" "$UNIT_DIR"
rm -rf "$OPT/src.new"
mkdir -p "$OPT/src.new"
# the repository without its local state
tar -C "$SRC" --exclude=.venv --exclude=.git --exclude=cellctl-data -cf - . | tar -C "$OPT/src.new" -xf -
rm -rf "$OPT/src"
mv "$OPT/src.new" "$OPT/src"
"$PYTHON" -m venv "$OPT/venv"
"$OPT/venv/bin/pip" install --quiet --upgrade pip
"$OPT/venv/bin/pip" install --quiet "$OPT/src[sim,vision,pylon,canopen,service]"

if [[ ! -e "$ETC/cell.yaml" ]]; then
  sed "s#^recipes_dir: .*#recipes_dir: $OPT/src/config/recipes#" \
    "$SRC/config/cell.example.yaml" > "$ETC/cell.yaml"
fi
if [[ ! -e "$ETC/cellctl.env" ]]; then
  install -m 640 "$SRC/deploy/cellctl.env.example" "$ETC/cellctl.env"
  echo "install.sh: edit $ETC/cellctl.env — the tokens in it are placeholders" >&2
fi
install -m 644 "$SRC/deploy/cellctl.service" "$UNIT_DIR/cellctl.service"

if [[ -z "$PREFIX" ]]; then
  chown -R root:cellctl "$ETC"
  chmod 750 "$ETC"
  chmod 640 "$ETC/cellctl.env"
  chown -R cellctl:cellctl "$VAR"
  systemctl daemon-reload
  systemctl enable cellctl.service
  echo "install.sh: installed; start with: systemctl start cellctl" >&2
  "$OPT/venv/bin/cellctl" config check "$ETC/cell.yaml" || \
    echo "install.sh: fix $ETC/cell.yaml before starting" >&2
else
  echo "install.sh: installed under $PREFIX (systemd untouched)" >&2
fi
