#!/usr/bin/env bash
# Install mikes on the robot's Raspberry Pi (run as root from a checkout):
#   sudo bash scripts/install.sh [--no-enable]
# Copies the checkout to /opt/mikes, runs setup.sh there (venv + package), creates the user
# `mikes` (in dialout), puts the config in /etc/mikes (an existing one is kept), the map in
# /etc/mikes/maps, the udev rules and the systemd unit, and enables the service.
#
# web.token: a config without a token of its own (none, or the shipped `change-me`) gets a
# random one (secrets.token_urlsafe, 32 characters); an existing token is never replaced. The
# config is readable only by root and the group mikes (0640 root:mikes): the token is not
# printed, the script says how to read it.
#
# DESTDIR=/some/dir (packaging, tests): every file goes under that directory and nothing of the
# running system changes — no root needed, no venv, no user, no udev or systemd calls.
set -euo pipefail
cd "$(dirname "$0")/.."
enable=1
[ "${1:-}" = "--no-enable" ] && enable=0
root="${DESTDIR:-}"
root="${root%/}"
if [ -z "$root" ] && [ "$(id -u)" -ne 0 ]; then
  echo "install.sh: run as root (sudo bash scripts/install.sh)" >&2
  exit 2
fi
staged() { [ -n "$root" ]; }

prefix=/opt/mikes
mkdir -p "$root$prefix"
# the code (no venv, no outputs) into /opt/mikes
tar --exclude=./.venv --exclude=./.git --exclude=./out --exclude=./logs -cf - . \
  | tar -C "$root$prefix" -xf -
staged || bash "$prefix/scripts/setup.sh"

if ! staged; then
  getent group mikes >/dev/null || groupadd --system mikes
  id mikes >/dev/null 2>&1 || useradd --system --gid mikes --home-dir /var/lib/mikes \
    --create-home --shell /usr/sbin/nologin mikes
  usermod -a -G dialout mikes
fi
owner=(-o mikes -g mikes)
staged && owner=()
install -d "${owner[@]}" "$root/var/lib/mikes" "$root/var/lib/mikes/out" \
  "$root/var/lib/mikes/logs"

install -d "$root/etc/mikes" "$root/etc/mikes/maps"
cp -n maps/* "$root/etc/mikes/maps/" 2>/dev/null || true
conf="$root/etc/mikes/mikes.yaml"
if [ ! -f "$conf" ]; then
  # the shipped defaults, with the map, logs and pictures in their installed places; written
  # unreadable to others from the first byte (the token goes in next)
  (umask 077
   sed -e 's|^\(  path: \)"\{0,1\}maps/|\1/etc/mikes/maps/|' \
       -e 's|^log_dir: .*|log_dir: /var/lib/mikes/logs|' \
       -e 's|^\(  output_dir: \).*|\1/var/lib/mikes/out|' \
       -e 's|^\(  wait_for_devices: \).*|\1true|' \
       config/mikes.yaml > "$conf")
  echo "install.sh: wrote /etc/mikes/mikes.yaml"
else
  echo "install.sh: kept the existing /etc/mikes/mikes.yaml"
fi
chmod 0640 "$conf"
staged || chown root:mikes "$conf"
# the standard library's secrets.token_urlsafe, by the same code `mikes config token` uses
case "$(python3 src/mikes/webtoken.py ensure "$conf")" in
  generated) echo "install.sh: generated a random web.token (the config is 0640 root:mikes);" \
                  "read it with: sudo grep '^  token:' /etc/mikes/mikes.yaml" ;;
  kept) echo "install.sh: kept the existing web.token" ;;
  *) echo "install.sh: cannot set web.token in /etc/mikes/mikes.yaml" >&2; exit 2 ;;
esac

install -D -m 0644 scripts/99-mikes.rules "$root/etc/udev/rules.d/99-mikes.rules"
install -D -m 0644 scripts/mikes.service "$root/etc/systemd/system/mikes.service"
if staged; then
  echo "install.sh: staged under $root (no user, udev or systemd changes)"
  exit 0
fi
udevadm control --reload-rules && udevadm trigger --subsystem-match=tty || true
systemctl daemon-reload
if [ "$enable" -eq 1 ]; then
  systemctl enable --now mikes.service
  echo "install.sh: mikes enabled; logs: journalctl -u mikes -f, /var/lib/mikes/logs"
fi
